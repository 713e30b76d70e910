"""The held-out recipe's evaluation (heldout.py): its messages, its paths, its scoring, and a short
run through the real binary."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

import heldout

sys.path.insert(0, str(heldout.ROOT / "tools" / "interop"))
from simproc import binary  # noqa: E402

BOOK = tomllib.loads((heldout.ROOT / "configs/codebook.toml").read_text())


def test_every_codebook_message_once():
    msgs = heldout.messages(BOOK)
    levels = len(BOOK["size"]["levels_m"])
    assert len(msgs) == (7 * 6 + 2 * 3) * levels
    keys = {(m["message"]["word"], m["message"]["level"], m["message"]["direction"]) for m in msgs}
    assert len(keys) == len(msgs)
    assert all(m["message"]["direction"] in ("right", "up", "toward") for m in msgs if m["shape"] in heldout.SIGN_FREE)


def test_the_packages_path_passes_the_waypoints_at_their_times_and_rests_at_the_ends():
    w = np.array([[0.0, 0, 0, 0], [1.5, 0.4, 0, 0], [3.0, 0.4, 0.3, 0], [4.0, 0, 0.3, -0.1]])
    p = heldout.paper_path(w, w[:, 0])
    assert np.allclose(p, w[:, 1:], atol=1e-6)
    dt = 1e-3
    ends = heldout.paper_path(w, np.array([0.0, dt, 4.0 - dt, 4.0]))
    assert np.linalg.norm(ends[1] - ends[0]) < 1e-5 and np.linalg.norm(ends[3] - ends[2]) < 1e-5


def test_scoring_matches_by_overlap_and_counts_misses_and_spurious():
    m = {"word": "stop", "level": 1, "direction": "up"}
    sent = [{"message": m, "shape": "square", "start_s": 10.0, "end_s": 18.0},
            {"message": {**m, "level": 2}, "shape": "square", "start_s": 30.0, "end_s": 38.0},
            {"message": m, "shape": "square", "start_s": 50.0, "end_s": 58.0}]
    reports = [{"start_s": 10.5, "end_s": 17.8, "meaning": m},
               {"start_s": 30.2, "end_s": 37.9, "meaning": m},      # a level off
               {"start_s": 42.0, "end_s": 46.0, "meaning": m}]      # overlaps nothing: spurious
    s = heldout.score(sent, reports)
    assert s["kinemes"] == 3 and s["spurious"] == 1
    assert abs(s["exact %"] - 100 / 3) < 1e-9 and abs(s["found %"] - 200 / 3) < 1e-9
    assert abs(s["word %"] - 200 / 3) < 1e-9 and abs(s["level %"] - 100 / 3) < 1e-9
    assert [x["read"] for x in s["misses"]] == [m, None]


def test_a_short_run_reads_the_kinemes_it_flew():
    # the first six messages: stop at the smallest level, every direction, the package's paths
    r = heldout.evaluate(Path(binary()), heldout.ROOT / "models/trajdecoder.onnx",
                         heldout.ROOT / "configs/codebook.toml", 8.0, "paper", seed=1, limit=6)
    assert r["kinemes"] == 6
    assert r["found %"] == 100.0, r["misses"]
    assert r["direction %"] >= 80.0, r["misses"]
    assert r["spurious"] <= 1, r
