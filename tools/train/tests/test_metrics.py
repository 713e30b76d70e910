"""metrics.py against hand-computed cases and the committed fixture the Rust evaluation reproduces."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import metrics

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def test_macro_f1_by_hand():
    # class 0: TP 1, FP 0, FN 1 -> 2/3; class 1: TP 2, FP 1, FN 0 -> 4/5
    assert metrics.macro_f1([0, 0, 1, 1], [0, 1, 1, 1]) == pytest.approx((2 / 3 + 4 / 5) / 2)


def test_macro_f1_leaves_out_classes_seen_nowhere_but_counts_predicted_ones():
    f1, present = metrics.f1_per_class([1, 1, 2], [1, 1, 3])
    assert present.tolist() == [False, True, True, True] + [False] * 6
    assert f1[1] == 1.0 and f1[2] == 0.0 and f1[3] == 0.0
    assert metrics.macro_f1([1, 1, 2], [1, 1, 3]) == pytest.approx(1 / 3)


def test_segmentation_f1_counts_every_pose():
    seg_true = np.array([[0, 0, 2, 2], [0, 0, 0, 0]])
    seg_pred = np.array([[0, 2, 2, 2], [0, 0, 0, 0]])
    assert metrics.macro_f1(seg_true, seg_pred) == pytest.approx(metrics.macro_f1(seg_true.ravel(), seg_pred.ravel()))
    # class 0: TP 5, FN 1 -> 10/11; class 2: TP 2, FP 1 -> 4/5
    assert metrics.macro_f1(seg_true, seg_pred) == pytest.approx((10 / 11 + 4 / 5) / 2)


def test_geodesic_error():
    t = np.array([[0, 0, 1.0]] * 4)
    p = np.array([[0, 0, 3.0], [1, 0, 0], [0, 0, -1], [0, 1, 1]])  # unnormalised on purpose
    np.testing.assert_allclose(metrics.geodesic_deg(t, p), [0, 90, 180, 45], atol=1e-9)
    # a dot product that rounds above 1 is clipped, not NaN
    assert metrics.geodesic_deg([[1.0, 0, 0]], [[1.0, 1e-9, 0]])[0] == pytest.approx(0, abs=1e-6)


def test_regression_metrics_use_only_communicative_windows():
    cls = np.array([0, 1, 2, 0])
    seg = np.zeros((4, 6), int)
    m = metrics.compute(cls, cls, seg, seg, size_true=[0, 0.5, 0.2, 0], size_pred=[9, 0.6, 0.1, -9],
                        normal_true=[[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 0, 0]],
                        normal_pred=[[0, 0, 0], [0, 0, 1], [np.cos(np.radians(20)), np.sin(np.radians(20)), 0], [1, 2, 3]])
    assert m["n_communicative"] == 2
    assert m["size_mae_m"] == pytest.approx(0.1)
    assert m["size_mse_m2"] == pytest.approx(0.01)
    assert m["eg_mean_deg"] == pytest.approx(10.0) and m["eg_median_deg"] == pytest.approx(10.0)
    assert m["acc_10deg"] == 50.0 and m["acc_30deg"] == 100.0
    assert m["f1_classif"] == 100.0 and m["accuracy_classif"] == 100.0


def test_score_is_the_papers_sum():
    assert metrics.score(0.9, 0.8, 0.05, 10.0) == pytest.approx(0.25 * (0.9 + 0.8 + 0.99 + 0.5))
    assert metrics.score(1.0, 1.0, 6.0, 25.0) == pytest.approx(0.5)  # terms clamp at 0
    m = metrics.compute([1, 2], [1, 2], [[1], [2]], [[1], [2]], [0.5, 0.5], [0.5, 0.5], [[0, 0, 1]] * 2, [[0, 0, 1]] * 2)
    assert m["score"] == pytest.approx(1.0)


def test_a_head_ablation_scores_only_the_heads_that_train():
    assert metrics.score(0.9, 0.8, 0.05, 10.0, heads=(True, False, False, False)) == pytest.approx(0.9)
    assert metrics.score(0.9, 0.8, 0.05, 10.0, heads=(True, True, False, False)) == pytest.approx(0.85)
    assert metrics.score(0.9, 0.8, 0.05, 10.0, heads=(True, False, True, False)) == pytest.approx((0.9 + 0.99) / 2)
    # an untrained head's noise does not move the score
    m = metrics.compute([1, 2], [1, 2], [[1], [2]], [[2], [1]], [0.5, 0.5], [9.0, 9.0], [[0, 0, 1]] * 2,
                        [[1, 0, 0]] * 2, heads=(True, False, False, False))
    assert m["score"] == pytest.approx(1.0) and m["f1_seg"] == 0.0
    with pytest.raises(ValueError):
        metrics.score(0.9, 0.8, 0.05, 10.0, heads=(False,) * 4)


def test_no_communicative_windows_gives_nan_regression_metrics():
    m = metrics.compute([0, 0], [0, 0], [[0], [0]], [[0], [0]], [0, 0], [1, 1], [[0, 0, 0]] * 2, [[0, 0, 1]] * 2)
    assert np.isnan(m["size_mae_m"]) and np.isnan(m["eg_mean_deg"])
    assert m["score"] == pytest.approx(0.5)


def test_outputs_argmax_path_equals_ids_path():
    rng = np.random.default_rng(0)
    logits, seg_logits = rng.normal(size=(8, 10)), rng.normal(size=(8, 12, 10))
    labels = {"class": rng.integers(0, 10, 8), "seg": rng.integers(0, 10, (8, 12)), "size": rng.random(8),
              "normal": np.tile([0.0, 0.0, 1.0], (8, 1))}
    out = {"class_logits": logits, "seg_logits": seg_logits, "size": rng.random(8), "normal": rng.normal(size=(8, 3))}
    a = metrics.compute_from_outputs(out, labels)
    b = metrics.compute(labels["class"], logits.argmax(-1), labels["seg"], seg_logits.argmax(-1), labels["size"],
                        out["size"], labels["normal"], out["normal"])
    assert a == b


def test_gaps_against_the_issue_targets():
    g = metrics.gaps({"f1_classif": 90.0, "f1_seg": 95.0, "size_mae_m": 0.07, "eg_mean_deg": 13.0,
                      "eg_median_deg": 6.0, "acc_30deg": 89.5})
    assert g["f1_classif"]["shortfall"] == pytest.approx(1.0) and not g["f1_classif"]["met"]
    assert g["f1_seg"]["met"] and g["eg_median_deg"]["met"]
    assert g["size_mae_m"]["shortfall"] == pytest.approx(0.01)


def test_committed_fixture_is_reproduced():
    case = json.loads((FIXTURES / "metrics_case.json").read_text())
    got = metrics.compute(case["class_true"], case["class_pred"], np.array(case["seg_true"]), np.array(case["seg_pred"]),
                          case["size_true"], case["size_pred"], case["normal_true"], case["normal_pred"], case["n_classes"])
    exp = case["expected"]
    assert set(got) == set(exp)
    for k, v in exp.items():
        if isinstance(v, list):
            assert [x is None for x in got[k]] == [x is None for x in v], k
            np.testing.assert_allclose([x for x in got[k] if x is not None], [x for x in v if x is not None], atol=1e-9)
        else:
            assert got[k] == pytest.approx(v, abs=1e-9), k
    # the case covers what it says it covers
    assert exp["f1_per_class"][9] is None                     # a class seen nowhere
    assert 8 not in case["class_true"] and 8 in case["class_pred"] and exp["f1_per_class"][8] == 0.0
    assert exp["f1_per_class"][7] == 0.0                      # never predicted right
    eg = metrics.geodesic_deg(np.array(case["normal_true"])[np.array(case["class_true"]) > 0],
                              np.array(case["normal_pred"])[np.array(case["class_true"]) > 0])
    assert np.min(np.abs(eg[:, None] - [10.0, 30.0])) > 0.1  # no error sits on a threshold
    assert 0 < exp["acc_10deg"] < exp["acc_30deg"] < 100
