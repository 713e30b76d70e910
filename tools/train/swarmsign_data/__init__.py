"""Reader for the swarmsign dataset shards (safetensors + numpy).

    from swarmsign_data import load_dataset
    ds = load_dataset("data/train")          # every shard, concatenated in sample order
    ds.poses.shape                           # (N, 360, 9): position (3) + R6D (6)

See loader.py for the layout and the label rules.
"""

from .loader import CLASS_NAMES, Dataset, load_dataset, load_shard, r6d_to_matrix

__all__ = ["CLASS_NAMES", "Dataset", "load_dataset", "load_shard", "r6d_to_matrix"]
