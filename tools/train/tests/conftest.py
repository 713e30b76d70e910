"""Shared test setup: the kit's folder on sys.path and a small synthetic dataset in the generator's format."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

KIT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(KIT))
sys.path.insert(0, str(KIT / "tests"))


@pytest.fixture(scope="session")
def synthetic_dir(tmp_path_factory) -> Path:
    """120 synthetic samples in 4 shards of 30 (tests/synthetic.py)."""
    from synthetic import write_dataset

    return write_dataset(tmp_path_factory.mktemp("synthetic"), samples=120, shard_size=30)
