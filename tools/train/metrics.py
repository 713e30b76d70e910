"""The paper's evaluation metrics ("Evaluation Metrics", "Training parameters"), in numpy float64.

One definition for training (early stopping), evaluate.py and the Rust evaluation, which must
reproduce fixtures/metrics_case.json to 1e-6. The rules, spelled out so that two implementations agree:

- F1 per class c: 2 TP / (2 TP + FP + FN). Macro F1 = mean over the classes that occur in the labels
  or the predictions (TP + FP + FN > 0); a class seen in neither is left out (sklearn's macro average
  over the union of labels). `f1_classif` uses one label per window, `f1_seg` one per pose (every
  pose of every window, communicative or not).
- Size: MAE and MSE of (size_pred - size_true) in m and m^2 over communicative windows (true class > 0).
- Normal: n_hat = normal_pred / |normal_pred| (float64; the label n is used as stored),
  E_G = arccos(clip(n . n_hat, -1, 1)) in
  degrees, over communicative windows; mean, median (numpy: the mean of the two middle values for an
  even count), and the share with E_G < 10 and < 30 degrees (strict).
- Percentages (F1, accuracies) are in % as in the paper's tables; `score` is the early-stopping sum
  1/4 (F1_classif + F1_seg + max(1 - MAE/5, 0) + max(1 - mean E_G / 20 deg, 0)) with F1 as fractions
  and MAE in m, literally as the paper writes it.
- A set without communicative windows gives NaN for the size and normal metrics and 0 for their score terms.
"""

from __future__ import annotations

import numpy as np

N_CLASSES = 10


def confusion(true: np.ndarray, pred: np.ndarray, n_classes: int = N_CLASSES) -> np.ndarray:
    """(n_classes, n_classes) counts, rows = true class, columns = predicted."""
    true = np.asarray(true, dtype=np.int64).ravel()
    pred = np.asarray(pred, dtype=np.int64).ravel()
    return np.bincount(true * n_classes + pred, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def f1_per_class(true, pred, n_classes: int = N_CLASSES) -> tuple[np.ndarray, np.ndarray]:
    """F1 per class (fraction) and the mask of classes present in labels or predictions."""
    cm = confusion(true, pred, n_classes).astype(np.float64)
    tp = np.diag(cm)
    fp = cm.sum(axis=0) - tp
    fn = cm.sum(axis=1) - tp
    denom = 2 * tp + fp + fn
    present = denom > 0
    f1 = np.where(present, 2 * tp / np.where(present, denom, 1.0), 0.0)
    return f1, present


def macro_f1(true, pred, n_classes: int = N_CLASSES) -> float:
    """Macro F1 (fraction) over the classes present in labels or predictions."""
    f1, present = f1_per_class(true, pred, n_classes)
    return float(f1[present].mean()) if present.any() else float("nan")


def geodesic_deg(n_true: np.ndarray, n_pred: np.ndarray) -> np.ndarray:
    """(N,) angle in degrees between unit n_true (N, 3) and n_pred (N, 3), which is normalised first."""
    t = np.asarray(n_true, dtype=np.float64)
    p = np.asarray(n_pred, dtype=np.float64)
    p = p / np.linalg.norm(p, axis=-1, keepdims=True)
    dot = np.clip(np.sum(t * p, axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(dot))


Heads = tuple[bool, bool, bool, bool]  # which of (class, seg, size, normal) train
ALL_HEADS: Heads = (True, True, True, True)


def score(f1_classif: float, f1_seg: float, size_mae_m: float, eg_mean_deg: float,
          heads: Heads = ALL_HEADS) -> float:
    """The paper's early-stopping score; F1 as fractions, MAE in m, mean E_G in degrees.

    `heads` (class, seg, size, normal) says which terms count: the mean of those. A head trained with
    loss weight 0 outputs noise, and a head-ablation run must not pick its best epoch on that noise."""
    size_term = 0.0 if np.isnan(size_mae_m) else max(1.0 - size_mae_m / 5.0, 0.0)
    normal_term = 0.0 if np.isnan(eg_mean_deg) else max(1.0 - eg_mean_deg / 20.0, 0.0)
    terms = [t for t, on in zip((f1_classif, f1_seg, size_term, normal_term), heads) if on]
    if not terms:
        raise ValueError("score: no head counts")
    return sum(terms) / len(terms)


def compute(class_true, class_pred, seg_true, seg_pred, size_true, size_pred, normal_true, normal_pred,
            n_classes: int = N_CLASSES, heads: Heads = ALL_HEADS) -> dict:
    """All metrics of the paper's Transformer column plus per-class F1 and the early-stopping score.

    class_* (N,) ints; seg_* (N, L) ints; size_* (N,) m; normal_* (N, 3)."""
    class_true = np.asarray(class_true, dtype=np.int64)
    comm = class_true > 0                                          # (N,)
    f1c = macro_f1(class_true, class_pred, n_classes)
    f1s = macro_f1(seg_true, seg_pred, n_classes)
    per_class, present = f1_per_class(class_true, class_pred, n_classes)
    seg_per_class, seg_present = f1_per_class(seg_true, seg_pred, n_classes)
    out = {
        "n": int(class_true.size),
        "n_communicative": int(comm.sum()),
        "f1_classif": 100.0 * f1c,
        "f1_seg": 100.0 * f1s,
        "f1_per_class": [100.0 * float(v) if m else None for v, m in zip(per_class, present)],
        "f1_seg_per_class": [100.0 * float(v) if m else None for v, m in zip(seg_per_class, seg_present)],
        "accuracy_classif": 100.0 * float(np.mean(class_true == np.asarray(class_pred))),
    }
    if comm.any():
        err = np.asarray(size_pred, dtype=np.float64)[comm] - np.asarray(size_true, dtype=np.float64)[comm]
        eg = geodesic_deg(np.asarray(normal_true)[comm], np.asarray(normal_pred)[comm])
        out.update({
            "size_mae_m": float(np.mean(np.abs(err))),
            "size_mse_m2": float(np.mean(err * err)),
            "eg_mean_deg": float(np.mean(eg)),
            "eg_median_deg": float(np.median(eg)),
            "acc_10deg": 100.0 * float(np.mean(eg < 10.0)),
            "acc_30deg": 100.0 * float(np.mean(eg < 30.0)),
        })
    else:
        nan = float("nan")
        out.update({k: nan for k in ("size_mae_m", "size_mse_m2", "eg_mean_deg", "eg_median_deg", "acc_10deg", "acc_30deg")})
    out["score"] = score(f1c, f1s, out["size_mae_m"], out["eg_mean_deg"], heads)
    return out


def compute_from_outputs(outputs: dict, labels: dict) -> dict:
    """Metrics from model outputs (class_logits (N, C), seg_logits (N, L, C), size (N,), normal
    (N, 3)) and dataset labels (keys as in the shards: class, seg, size, normal). Predictions are
    argmax of the logits (the first maximum on ties)."""
    return compute(
        labels["class"], np.argmax(outputs["class_logits"], axis=-1),
        labels["seg"], np.argmax(outputs["seg_logits"], axis=-1),
        labels["size"], outputs["size"], labels["normal"], outputs["normal"],
        n_classes=outputs["class_logits"].shape[-1],
    )


# The paper's numbers (Transformer column, "Performance of the Transformer ..." table, test set) and
# its per-class F1 table; the targets are these values.
PAPER_TRANSFORMER = {
    "f1_classif": 91.13, "f1_seg": 94.16, "size_mae_m": 0.057, "size_mse_m2": 0.0061,
    "eg_mean_deg": 13.39, "eg_median_deg": 5.99, "acc_10deg": 69.7, "acc_30deg": 90.9,
}
PAPER_PER_CLASS_F1 = [95, 87, 89, 90, 91, 88, 95, 94, 94, 88]  # class ids 0..9
# Higher is better for these; lower for the rest.
HIGHER_IS_BETTER = {"f1_classif", "f1_seg", "acc_10deg", "acc_30deg"}
# The targets (item 7): the paper's Transformer numbers, rounded as the issue states them.
TARGETS = {
    "f1_classif": 91.0, "f1_seg": 94.0, "size_mae_m": 0.06, "eg_mean_deg": 13.4,
    "eg_median_deg": 6.0, "acc_30deg": 90.0,
}


def gaps(metrics: dict, targets: dict = TARGETS) -> dict:
    """Per target: (value, target, shortfall >= 0 when missed else 0, met)."""
    out = {}
    for k, t in targets.items():
        v = metrics[k]
        miss = (t - v) if k in HIGHER_IS_BETTER else (v - t)
        out[k] = {"value": v, "target": t, "shortfall": max(miss, 0.0), "met": bool(miss <= 0)}
    return out
