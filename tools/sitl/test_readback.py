"""readback.py on a dry run: the flight's message steps are found in its log, each is observed
from its own receiver and decoded, and the readings are scored against what the steps said."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "interop"))
from simproc import REPO, binary  # noqa: E402


def test_a_dry_run_reads_back(tmp_path):
    log = tmp_path / "log"
    subprocess.run([binary(), "fly", "--dry-run", "configs/scripts/messages.toml", "--log-dir", str(log)],
                   cwd=REPO, check=True, capture_output=True, timeout=300)
    out = tmp_path / "readings.json"
    done = subprocess.run([sys.executable, str(HERE / "readback.py"), str(log), "--swarmsign", binary(),
                           "--json", str(out)], cwd=REPO, check=True, capture_output=True, text=True,
                          timeout=600)
    readings = json.loads(out.read_text())
    assert [(r["step"], r["word"], r["level"], r["direction"]) for r in readings] == [
        (2, "orbit", 2, "right"), (3, "alert", 1, "up")]
    assert abs(readings[0]["receiver"][0] + 4.0) < 0.05, readings[0]  # 4 m south, as the script says
    # the orbit reads back whole: its receiver looks at it from where the script put it
    assert readings[0]["read"] is not None and readings[0]["read"]["word"] == "orbit", readings[0]
    assert "2 messages (as-flown): exact" in done.stdout, done.stdout


def test_a_flight_on_another_codebook_reads_back_on_it(tmp_path):
    """readback_coarse.toml (the coarse codebook, levels 0.6 and 1.0 m) flown dry and read with
    --codebook: the readings name that codebook's levels, and the orbit at 1.0 m reads as level 1,
    which the shipped codebook (top level 0.9 m, level 3) would call something else."""
    log = tmp_path / "log"
    subprocess.run([binary(), "fly", "--dry-run", "docs/sitl/scripts/readback_coarse.toml", "--log-dir", str(log)],
                   cwd=REPO, check=True, capture_output=True, timeout=600)
    out = tmp_path / "readings.json"
    subprocess.run([sys.executable, str(HERE / "readback.py"), str(log), "--swarmsign", binary(),
                    "--codebook", "configs/codebook_coarse.toml", "--json", str(out)],
                   cwd=REPO, check=True, capture_output=True, text=True, timeout=900)
    readings = json.loads(out.read_text())
    assert len(readings) == 9, readings
    read = [r["read"] for r in readings if r["read"]]
    assert len(read) >= 6, readings
    assert all(r["level"] in (0, 1) for r in read), read
    orbit = next(r for r in readings if r["word"] == "orbit")
    assert orbit["level"] == 1 and orbit["read"] == {"word": "orbit", "level": 1, "direction": "right"}, orbit


def test_distortions_take_apart_what_was_flown():
    """readback.py --distortion: a circle in the north-down plane flown 0.2 s late, 0.8 times as
    wide north, with a sideways wander (east, out of the plane) and a wobble in the plane."""
    sys.path.insert(0, str(HERE))
    from readback import distort

    start, end = 5.0, 13.0

    def plan(t):
        u = np.clip((t - start) / (end - start), 0, 1) * 2 * np.pi
        return np.column_stack([0.3 * np.sin(u), np.zeros_like(u), -1.4 + 0.3 * (1 - np.cos(u))])

    sp_t = np.arange(0, 20, 0.05)
    setpoints = np.column_stack([sp_t, plan(sp_t)])
    t = np.arange(0, 20, 0.01)
    late = plan(t - 0.2)
    wander = 0.05 * np.sin(2 * np.pi * t / 3.0)
    wobble = 0.02 * np.sin(2 * np.pi * t / 0.7)
    flown = late * [0.8, 1, 1] + np.column_stack([wobble, 0.1 + wander, np.zeros_like(t)])
    path = np.column_stack([t * 1e6, flown, np.ones_like(t), np.zeros((len(t), 3))])
    kinemes = {2: (start, end)}
    inside = (t > start - 0.5) & (t < end + 0.5)  # past the blend
    outside = (t < start - 1.0) | (t > end + 1.0)

    def part(kind):
        out = distort(path, setpoints, kinemes, kind)
        assert np.array_equal(out[outside], path[outside]), kind  # only the kineme's stretch changes
        assert np.array_equal(out[:, 4:], path[:, 4:]), kind      # attitudes as flown
        return out[inside, 1:4]

    def close(a, b, tol, what):
        err = np.abs(a - b).max()
        assert err < tol, f"{what}: {err:.4f} m"

    mean = flown[inside].mean(axis=0)
    lagged = late[inside] + (mean - late[inside].mean(axis=0))
    close(part("plan"), lagged, 0.02, "the lagged plan")
    fitted = part("lag-gain")
    close(fitted[:, 0], 0.8 * late[inside, 0] + (mean[0] - 0.8 * late[inside, 0].mean()), 0.02, "north's gain")
    close(fitted[:, 1], np.full(inside.sum(), mean[1]), 0.02, "east, a flat plan: its mean")
    residual = part("residual") - part("plan")
    close(residual[:, 1], wander[inside] - wander[inside].mean(), 0.02, "the wander is residual")
    assert np.abs(residual[:, 0]).max() > 0.015, "the wobble is residual too"
    in_plane, out_of_plane = part("in-plane"), part("out-of-plane")
    close(in_plane[:, [0, 2]], flown[inside][:, [0, 2]], 1e-9, "in-plane keeps the plane as flown")
    close(in_plane[:, 1], np.full(inside.sum(), mean[1]), 0.02, "... and flattens the wander")
    close(out_of_plane[:, 1], flown[inside, 1], 1e-9, "out-of-plane keeps the wander")
    close(out_of_plane[:, [0, 2]], lagged[:, [0, 2]], 0.02, "... on the lagged plan")
