"""The image baselines: the PCA plane (plane.py), windows drawn as images (images.py), ResNet32 and
the ViT (image_models.py: shapes, ONNX parity) and their training loop (train_images.py)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

import export
import train_images
from image_models import ImageConfig, ResNet32, build_image_model
from images import render, view_basis, window_normals
from plane import pca_normal

SIZE = 64


def _random_normal(seed: int) -> np.ndarray:
    n = np.random.default_rng(seed).normal(size=3)
    return n / np.linalg.norm(n)


def _in_plane(xy: np.ndarray, normal: np.ndarray, centre=(0.5, -1.0, 4.0)) -> np.ndarray:
    """(n, 2) plane coordinates -> (n, 3) positions in the plane of `normal` through `centre`."""
    u, v, _ = view_basis(normal)
    return np.asarray(centre) + xy[:, :1] * u + xy[:, 1:] * v


def _star(n: int = 300) -> np.ndarray:
    """A five-pointed star (no symmetry that hides a mirror or a turn of the image), (n, 2) m."""
    angles = np.pi / 2 + np.arange(11) * 4 * np.pi / 5
    tips = 0.3 * np.stack([np.cos(angles), np.sin(angles)], 1)
    t = np.linspace(0, 10, n)
    k = np.minimum(t.astype(int), 9)
    return tips[k] + (t - k)[:, None] * (tips[k + 1] - tips[k])


def test_pca_finds_the_plane_of_planar_points_in_any_batch_shape():
    n = _random_normal(0)
    pts = _in_plane(np.random.default_rng(1).uniform(-1, 1, (50, 2)), n)
    assert abs(abs(pca_normal(pts) @ n) - 1) < 1e-9
    batch = np.stack([pts, _in_plane(pts[:, :2], _random_normal(2))])
    assert pca_normal(batch).shape == (2, 3)


def test_the_view_is_the_observers_own_for_a_plane_facing_the_camera():
    np.testing.assert_allclose(view_basis(np.array([0.0, 0.0, 2.0])), np.eye(3))
    np.testing.assert_allclose(view_basis(np.array([0.0, 0.0, -1.0])), np.eye(3))  # the sign never mirrors
    for seed in range(5):
        basis = view_basis(_random_normal(seed))
        np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(basis) == pytest.approx(1.0) and basis[2, 2] >= 0
    # facing the camera, a point to the right (x) and one below (y) land in the right column / bottom row
    pts = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 3.0], [0.0, 1.0, 3.0]])
    image = render(pts, np.array([0.0, 0.0, 1.0]), SIZE)
    assert image[1, SIZE - 2] > 0.5 and image[SIZE - 2, 1] > 0.5 and image[SIZE - 2, SIZE - 2] == 0  # 1 px margin


def test_a_circle_seen_along_its_normal_is_a_ring_that_fills_the_image():
    n = _random_normal(3)
    t = np.linspace(0, 2 * np.pi, 360)
    image = render(_in_plane(0.4 * np.stack([np.cos(t), np.sin(t)], 1), n), n, SIZE)
    assert image.dtype == np.float32 and image.min() == 0 and image.max() == 1
    rows, cols = np.nonzero(image > 0.25)
    assert rows.min() <= 1 and rows.max() >= SIZE - 2 and cols.min() <= 1 and cols.max() >= SIZE - 2  # fills it
    c = (SIZE - 1) / 2
    radius = np.hypot(rows - c, cols - c)
    assert np.all(np.abs(radius - (c - 1)) < 1.5), "every lit pixel on the ring"
    yy, xx = np.mgrid[:SIZE, :SIZE]
    ring = np.abs(np.hypot(yy - c, xx - c) - (c - 1)) < 0.5
    assert image[ring].mean() > 0.5 and image[np.hypot(yy - c, xx - c) < c - 4].max() == 0  # an empty inside
    # the scale is not the distance's: the same circle twice as large draws the same image
    big = render(_in_plane(0.8 * np.stack([np.cos(t), np.sin(t)], 1), n, centre=(2, 1, 6)), n, SIZE)
    np.testing.assert_allclose(big, image, atol=1e-5)


def test_the_estimated_normal_draws_a_clean_planar_kineme_as_the_true_one():
    n = _random_normal(4)
    poses = np.zeros((1, 300, 9), np.float32)
    poses[0, :, :3] = _in_plane(_star(), n)

    class Window:  # what window_normals reads of a Dataset
        communicative = np.array([True])
        normal = n[None].astype(np.float32)

    Window.poses = poses
    gt, est = window_normals(Window, "gt"), window_normals(Window, "pca")
    assert abs(abs(gt[0] @ est[0]) - 1) < 1e-5
    a, b = render(poses[0, :, :3], gt[0], SIZE), render(poses[0, :, :3], est[0], SIZE)
    assert np.abs(a - b).max() < 0.02 and a.sum() > 100
    # a turned normal draws another image: the comparison above is not trivially true
    other = render(poses[0, :, :3], n + np.array([0.3, 0.0, 0.0]), SIZE)
    assert np.abs(a - other).max() > 0.5


def test_resnet32_has_32_layers_and_both_models_classify_images():
    torch.manual_seed(0)
    resnet = build_image_model(ImageConfig(arch="resnet32", image_size=32)).eval()
    assert isinstance(resnet, ResNet32)
    weighted = [m for m in resnet.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    assert len(weighted) == 32 and len(resnet.blocks) == 15
    for cfg in (ImageConfig(arch="resnet32", image_size=32), ImageConfig(arch="vit", image_size=32, n_layer=2)):
        assert build_image_model(cfg).eval()(torch.rand(3, 1, 32, 32)).shape == (3, 10)
    with pytest.raises(ValueError):
        ImageConfig(arch="vit", image_size=36)
    with pytest.raises(ValueError):
        ImageConfig(normal_source="oracle")


@pytest.mark.filterwarnings("ignore")  # the TorchScript exporter's tracer notices
@pytest.mark.parametrize("arch", ["resnet32", "vit"])
def test_image_models_export_to_onnx_with_parity(tmp_path, arch):
    import onnxruntime as ort

    torch.manual_seed(1)
    model = build_image_model(ImageConfig(arch=arch, image_size=32, n_layer=2)).eval()
    path = tmp_path / f"{arch}.onnx"
    torch.onnx.export(model, (torch.rand(2, 1, 32, 32),), str(path), dynamo=False, opset_version=export.OPSET,
                      input_names=["images"], output_names=["class_logits"],
                      dynamic_axes={"images": {0: "batch"}, "class_logits": {0: "batch"}})
    x = torch.rand(5, 1, 32, 32)
    got = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, {"images": x.numpy()})[0]
    with torch.no_grad():
        assert np.abs(got - model(x).numpy()).max() <= export.PARITY_TOL


def test_train_images_trains_resumes_and_evaluates(synthetic_dir, tmp_path):
    common = [f"--train_dir={synthetic_dir}", "--val_fraction=0.2", f"--out_dir={tmp_path}", "--arch=vit",
              "--image_size=16", "--d_model=16", "--n_head=2", "--n_layer=1", "--d_ff=32", "--batch_size=32",
              "--progress=False", "--num_threads=1", "--normal_source=gt"]
    info = train_images.main(common + ["--max_epochs=1"])
    assert info["state"]["epoch"] == 1 and info["train_samples"] == 96 and info["val_samples"] == 24
    info = train_images.main(common + ["--max_epochs=2", "--init_from=resume"])
    with (tmp_path / "metrics.csv").open() as f:
        assert [r["epoch"] for r in csv.DictReader(f)] == ["1", "2"]
    report = train_images.evaluate(tmp_path / "best.pt", synthetic_dir)
    assert report["model_args"]["normal_source"] == "gt" and report["metrics"]["n"] == 120
    assert 0 <= report["metrics"]["f1_classif"] <= 100 and set(report["pca_normal"]) == {
        "eg_mean_deg", "eg_median_deg", "acc_10deg", "acc_30deg"}
    with pytest.raises(ValueError, match="normal_source"):
        train_images.main(common + ["--normal_source=oracle"])
