"""demo_eval.py (recorded demos decoded offline) and the receiver's segment normal in evaluate.py."""

from __future__ import annotations

import json

import numpy as np

from demo_eval import load_stream, quat_to_r6d, score_reports
from evaluate import segment_normals


def test_r6d_is_the_first_two_columns_of_the_rotation():
    q = np.array([[1.0, 0, 0, 0], [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]])  # identity, 90° about z
    r6d = quat_to_r6d(q)
    assert np.allclose(r6d[0], [1, 0, 0, 0, 1, 0])
    # R z(90°): x -> y, y -> -x
    assert np.allclose(r6d[1], [0, 1, 0, -1, 0, 0], atol=1e-12)


def test_streams_are_ordered_and_resampled_at_30_hz(tmp_path):
    rows = [{"t": t, "p": [t, 0, 3], "q": [1, 0, 0, 0]} for t in (0.0, 0.2, 0.1, 1.0)]
    path = tmp_path / "rx0.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    grid, feats = load_stream(path)
    assert np.allclose(np.diff(grid), 1 / 30)
    assert grid[0] == 0.0 and grid[-1] < 1.0
    assert np.allclose(feats[:, 0], grid, atol=1e-6)  # x = t, linearly interpolated
    assert feats.shape[1] == 9


def test_reports_are_scored_as_the_demo_scores_them():
    sent = [{"start_s": 10.0, "end_s": 18.0, "message": {"word": "stop", "level": 1, "direction": "up"}},
            {"start_s": 30.0, "end_s": 38.0, "message": {"word": "orbit", "level": 0, "direction": "left"}}]
    reports = [
        {"start_s": 10.3, "end_s": 17.9, "decoded_at_s": 18.6, "meaning": sent[0]["message"]},
        {"start_s": 21.0, "end_s": 24.0, "decoded_at_s": 24.5, "meaning": sent[0]["message"]},  # spurious
        {"start_s": 30.1, "end_s": 38.2, "decoded_at_s": 38.9,
         "meaning": {"word": "orbit", "level": 1, "direction": "left"}},  # wrong level
    ]
    s = score_reports(sent, reports)
    assert s["exact %"] == 50.0 and s["decoded"] == 2 and s["spurious"] == 1
    assert np.isclose(s["latency median s"], 0.75) and np.isclose(s["latency max s"], 0.9)


def test_loops_that_reverse_the_swept_area_do_not_flip_the_normal():
    # as src/eval/pca.rs tests it: a counter-clockwise circle about +z with clockwise epicycles
    # whose swept area outweighs the circle's
    t = np.linspace(0, 2 * np.pi, 240, endpoint=False)
    poses = np.zeros((1, 360, 9), np.float32)
    poses[0, :, 2] = 4.0
    poses[0, 60:300, 0] = np.cos(t) + 0.3 * np.cos(15 * t)
    poses[0, 60:300, 1] = np.sin(t) - 0.3 * np.sin(15 * t)
    seg = np.zeros((1, 360), np.uint8)
    seg[0, 60:300] = 2  # circle
    n = segment_normals(poses, np.array([2]), seg, np.zeros((1, 3)))
    assert np.allclose(n[0], [0, 0, 1], atol=1e-6)
