"""Pose windows as images for the image baselines (the paper's "Creation of an image dataset").

The paper saves each trajectory as an image "created using either the ground-truth normal or the
estimated one, which is used as the normal of the image plane viewed from the observer. The distance
is not taken into consideration so that all trajectories fit the whole image support." Read here as:

- what is drawn: the whole window's positions, as the observer saw them (the communicative part is
  known only from the labels, and a class-0 window has none);
- the plane: the ground-truth normal (`normal_source` 'gt'; class-0 windows have no label normal and
  take the estimated one) or the estimated normal, the PCA of the window's positions ('pca', plane.py);
- the view: a camera looking along the normal from the observer's side (the normal turned to depth
  >= 0, so the sign of a normal never mirrors an image), its x and y axes the observer's right and
  down turned by the smallest rotation that takes the depth axis onto the normal;
- the scale: the drawing's bounding box centred and scaled, aspect kept, to fill the image less a
  1 px margin, whatever the distance or size;
- the drawing: the path as an anti-aliased line (resampled every <= 0.5 px and splatted bilinearly,
  ~1 for a line through a pixel centre, clipped to 1), one channel, stored as uint8.

The paper's images are 740 x 740 px; the kit renders `image_size` (train_images.py, 64 by default)
px, what a 2-core CPU can train ResNet32 on in minutes (ResNet32 itself is built for CIFAR's 32 px).
"""

from __future__ import annotations

import numpy as np

from plane import pca_normal

NORMAL_SOURCES = ("pca", "gt")
MARGIN_PX = 1
STEP_PX = 0.5  # the drawn path's resampling step: no pixel along a line is skipped


def view_basis(normal: np.ndarray) -> np.ndarray:
    """(3, 3) rows u, v, n: the image's x and y axes and its viewing direction (observer frame) for
    a plane of normal `normal` (any sign, any norm > 0). n is the unit normal turned to depth >= 0;
    u, v are the observer's x (right) and y (down) turned by the rotation that takes z onto n along
    the great circle (Rodrigues' formula with cos = n_z; never singular since n_z >= 0)."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if n[2] < 0:
        n = -n
    a = 1.0 / (1.0 + n[2])
    u = np.array([1.0 - a * n[0] ** 2, -a * n[0] * n[1], -n[0]])
    v = np.array([-a * n[0] * n[1], 1.0 - a * n[1] ** 2, -n[1]])
    return np.stack([u, v, n])


def plane_coordinates(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(n, 3) positions (m) -> (n, 2) their coordinates (m) along the image's x and y axes."""
    basis = view_basis(normal)
    return np.asarray(points, dtype=np.float64) @ basis[:2].T


def rasterise(xy: np.ndarray, size: int) -> np.ndarray:
    """(n, 2) path in plane coordinates -> (size, size) f32 image in [0, 1] (row = y, column = x),
    the path's bounding box centred and scaled (aspect kept) to fill the image less MARGIN_PX."""
    lo, hi = xy.min(0), xy.max(0)
    scale = (size - 1 - 2 * MARGIN_PX) / max(float((hi - lo).max()), 1e-12)
    px = (xy - (lo + hi) / 2) * scale + (size - 1) / 2         # (n, 2) pixel coordinates
    delta = np.diff(px, axis=0)                                # (n-1, 2)
    length = np.hypot(delta[:, 0], delta[:, 1])                # (n-1,) px
    steps = np.maximum(1, np.ceil(length / STEP_PX)).astype(np.int64)
    first = np.repeat(np.cumsum(steps) - steps, steps)         # index of each sample's segment start
    t = (np.arange(steps.sum()) - first) / np.repeat(steps, steps)
    samples = np.repeat(px[:-1], steps, axis=0) + t[:, None] * np.repeat(delta, steps, axis=0)
    weight = np.repeat(length / steps, steps)                  # the path length each sample stands for
    samples = np.concatenate([samples, px[-1:]])
    weight = np.concatenate([weight, [STEP_PX]])
    corner = np.floor(samples).astype(np.int64)                # (m, 2) lower-left pixel
    frac = samples - corner
    image = np.zeros(size * size)
    for dx in (0, 1):
        for dy in (0, 1):
            w = weight * np.abs(1 - dx - frac[:, 0]) * np.abs(1 - dy - frac[:, 1])
            col, row = np.minimum(corner[:, 0] + dx, size - 1), np.minimum(corner[:, 1] + dy, size - 1)
            image += np.bincount(row * size + col, weights=w, minlength=size * size)
    return np.clip(image, 0.0, 1.0).reshape(size, size).astype(np.float32)


def render(points: np.ndarray, normal: np.ndarray, size: int) -> np.ndarray:
    """(n, 3) positions seen along `normal` -> (size, size) f32 image in [0, 1]."""
    return rasterise(plane_coordinates(points, normal), size)


def window_normals(ds, source: str) -> np.ndarray:
    """(N, 3) the normal each window of a Dataset is drawn on ('pca' or 'gt', see the module doc)."""
    if source not in NORMAL_SOURCES:
        raise ValueError(f"normal_source must be one of {NORMAL_SOURCES}, got {source!r}")
    normals = pca_normal(ds.poses[:, :, :3])                   # (N, 3)
    if source == "gt":
        comm = ds.communicative
        normals[comm] = ds.normal[comm]
    return normals


def render_windows(poses: np.ndarray, normals: np.ndarray, size: int) -> np.ndarray:
    """(N, L, 9) pose windows, (N, 3) normals -> (N, size, size) uint8 images."""
    out = np.empty((len(poses), size, size), dtype=np.uint8)
    for i in range(len(poses)):
        out[i] = np.round(255 * render(poses[i, :, :3], normals[i], size))
    return out
