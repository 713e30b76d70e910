"""The plane of a set of positions by PCA: the paper's normal baseline ("Multiple models
comparison": the eigenvector of the smallest eigenvalue is the normal of the motion plane), the
estimated normal the image baselines render on (images.py), and the receiver's segment normal
(evaluate.py). The Python twin of src/eval/pca.rs, sign rules included.

PCA fixes the plane, not the sign. `signed_normal` takes the sign as the labels do: from the
traversal (the swept area of the path smoothed over SIGN_SMOOTH samples, the right-hand rule), and
for the shapes whose traversal fixes none (SIGN_FREE) towards the camera (n . centre <= 0).
"""

from __future__ import annotations

import numpy as np

SIGN_FREE = (7, 8)  # lemniscate, lissajous: the traversal fixes no normal sign
SIGN_SMOOTH = 30    # samples (1 s at 30 Hz): src/eval/pca.rs, SIGN_SMOOTH_S


def pca_normal(points: np.ndarray) -> np.ndarray:
    """(..., n, 3) positions -> (..., 3) unit normal of their best-fit plane, sign arbitrary: the
    eigenvector of the smallest eigenvalue of the scatter about the mean (float64)."""
    d = np.asarray(points, dtype=np.float64)
    d = d - d.mean(axis=-2, keepdims=True)
    scatter = np.swapaxes(d, -1, -2) @ d                      # (..., 3, 3)
    _, vectors = np.linalg.eigh(scatter)                      # eigenvalues ascending
    return vectors[..., :, 0]


def smooth(p: np.ndarray, k: int) -> np.ndarray:
    """Moving average over k samples (fewer when p is short), as src/eval/pca.rs smooths."""
    k = max(1, min(k, len(p) // 2))
    return np.stack([np.convolve(p[:, j], np.ones(k) / k, mode="valid") for j in range(3)], 1)


def signed_normal(points: np.ndarray, cls: int) -> np.ndarray:
    """The PCA normal of (n >= 3, 3) positions of a kineme of class `cls`, signed as the labels are."""
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(0)
    n = pca_normal(p)
    if cls in SIGN_FREE:
        return -n if n @ c > 0 else n
    q = smooth(p, SIGN_SMOOTH)
    area = np.cross(q[:-1] - c, q[1:] - c).sum(0)
    return -n if n @ area < 0 else n
