"""Dataset generation speed: swarmsign (Rust) vs a straightforward Python pipeline, in one run.

The Python reference does the same steps as src/dataset, per sample and with the same retry loop:
draw the class and the kineme (size, T_exec, centre, normal, in-plane angle), place the canonical
waypoints, add controller noise, solve the degree-8 minimum-snap trajectory with
`minsnap_trajectories.generate_trajectory` (rest-to-rest), check the vehicle limits on a dense
sampling (100 Hz), draw the window offset, build and check the random walks the window needs,
sample 360 poses at 30 Hz, orientation from differential flatness, observation noise (depth-
dependent, dropouts, outliers), SNR with the floor. It is vectorised with numpy where that is
natural, and it is single-process, as such a pipeline usually is.

The Rust side is measured with the binary when it has the `dataset` subcommand
(`swarmsign dataset --config train.toml --out TMP`, samples from the config overridden), else with
the release test harness (`cargo test --release --test dataset -- --ignored speed`).

Run from the repository root:

  .venv/bin/python tools/bench/dataset_speed.py --python-samples 200 --rust-samples 20000
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from minsnap_trajectories import Waypoint, compute_trajectory_derivatives, generate_trajectory

ROOT = Path(__file__).resolve().parents[2]
# Evaluating exactly at a trajectory's end time trips the package's bounds warning; it clamps.
warnings.filterwarnings("ignore", "Query points outside of bounds")
G = 9.80665
GRAV = np.array([0.0, G, 0.0])  # observer frame, y down
RATE, WINDOW, HOVER = 30.0, 360, 0.5
LIMITS = dict(thrust_min=0.5 * G, thrust_max=2.0 * G, rate=np.radians(220.0), speed=3.0, tilt=np.radians(35.0))


# ------------------------------------------------------------------ shapes (unit diameter)


def _normalise(p: np.ndarray) -> np.ndarray:
    p = p - (p.min(axis=0) + p.max(axis=0)) / 2
    d = np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)).max()
    return p / d


def _polygon(n: int, phase: float) -> np.ndarray:
    a = phase + 2 * np.pi * np.arange(n + 1) / n
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def _curve(name: str, n: int) -> np.ndarray:
    t = 2 * np.pi * np.linspace(0, 1, n)
    if name == "circle":
        return np.stack([np.cos(t), np.sin(t)], 1)
    if name == "spiral":
        r = 0.1 + 0.9 * t / (2 * np.pi)
        return np.stack([r * np.cos(2 * t), r * np.sin(2 * t)], 1)
    if name == "heart":
        return np.stack([-16 * np.sin(t) ** 3, 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)], 1)
    if name == "lemniscate":
        d = 1 + np.sin(t) ** 2
        return np.stack([np.cos(t) / d, np.sin(t) * np.cos(t) / d], 1)
    if name == "lissajous":
        return np.stack([np.sin(3 * t), np.sin(2 * t)], 1)
    r = np.cos(2 * t)  # rose
    return np.stack([r * np.cos(t), r * np.sin(t)], 1)


def _star() -> np.ndarray:
    a = np.pi / 2 + np.pi * np.arange(11) / 5
    r = np.where(np.arange(11) % 2 == 0, 1.0, 0.382)
    return np.stack([r * np.cos(a), r * np.sin(a)], 1)


SHAPES = [
    _normalise(_polygon(4, np.pi / 4)), _normalise(_curve("circle", 16)), _normalise(_polygon(3, np.pi / 2)),
    _normalise(_curve("spiral", 17)), _normalise(_star()), _normalise(_curve("heart", 17)),
    _normalise(_curve("lemniscate", 17)), _normalise(_curve("lissajous", 25)), _normalise(_curve("rose", 25)),
]


# ------------------------------------------------------------------ pipeline


def rotation_to(n: np.ndarray, angle: float) -> np.ndarray:
    z = np.array([0.0, 0.0, 1.0])
    v, c = np.cross(z, n), float(z @ n)
    if c < -0.999999:
        align = np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        align = np.eye(3) + vx + vx @ vx / (1 + c)
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    spin = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    return spin @ align


def minsnap(points: np.ndarray, times: np.ndarray):
    t = np.concatenate([[0.0], np.cumsum(times)])
    zero = np.zeros(3)
    wps = []
    for i, (ti, p) in enumerate(zip(t, points)):
        if i in (0, len(points) - 1):
            wps.append(Waypoint(time=float(ti), position=p, velocity=zero, acceleration=zero))
        else:
            wps.append(Waypoint(time=float(ti), position=p))
    return generate_trajectory(wps, 8, algorithm="closed-form"), t[-1]


def feasible(traj, duration: float) -> bool:
    ts = np.linspace(0, duration, max(int(duration * 100), 2))
    d = compute_trajectory_derivatives(traj, ts, 4)
    v, a, j = d[1], d[2], d[3]
    f = a - GRAV
    fn = np.linalg.norm(f, axis=1)
    up = -GRAV / G
    fu = f @ up
    rate = np.linalg.norm(np.cross(j, f), axis=1) / fn**2
    return bool(
        (np.linalg.norm(v, axis=1) <= LIMITS["speed"]).all()
        and (fn <= LIMITS["thrust_max"]).all() and (fn >= LIMITS["thrust_min"]).all()
        and (fu >= np.cos(LIMITS["tilt"]) * fn).all() and (rate <= LIMITS["rate"]).all()
    )


def walk(rng, anchor: np.ndarray, need: float, reverse: bool):
    pts, times, total, cur = [anchor], [], 0.0, anchor
    lo, hi = np.array([-6.0, -6.0, 0.3]), np.array([6.0, 6.0, 7.0])
    while total < need or not times:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        raw = cur + d * rng.uniform(0.2, 1.5)
        nxt = np.clip(np.where(raw > hi, 2 * hi - raw, np.where(raw < lo, 2 * lo - raw, raw)), lo, hi)
        length = np.linalg.norm(nxt - cur)
        t = max(length / rng.uniform(0.2, 1.2), np.sqrt(7.5 * length / 2.0), 0.2)
        pts.append(nxt)
        times.append(t)
        total += t
        cur = nxt
    if reverse:
        pts, times = pts[::-1], times[::-1]
    return minsnap(np.array(pts), np.array(times))


def diameter(p: np.ndarray) -> float:
    return float(np.sqrt(((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)).max())


def attitude(acc: np.ndarray, yaw: float) -> np.ndarray:
    f = acc - GRAV
    z = f / np.linalg.norm(f, axis=1, keepdims=True)
    xc = np.array([np.sin(yaw), 0.0, -np.cos(yaw)])
    y = np.cross(z, xc)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.concatenate([x, y], axis=1)  # R6D


def sample(rng) -> dict | None:
    cls = int(rng.integers(0, 10))
    for _ in range(1000):
        yaw = rng.uniform(-np.pi, np.pi)
        centre = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0.5, 6)])
        if cls > 0:
            size = rng.uniform(0.01, 1.0)
            k = max(int(round(rng.uniform(3, 12) * RATE)), 2)
            t_exec = k / RATE
            n = rng.normal(size=3)
            n /= np.linalg.norm(n)
            pts = centre + (rotation_to(n, rng.uniform(0, 2 * np.pi)) @ np.c_[SHAPES[cls - 1], np.zeros(len(SHAPES[cls - 1]))].T).T * size
            pts = pts + rng.normal(scale=0.02 * size, size=pts.shape)
            seg_len = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            kin, _ = minsnap(pts, t_exec * seg_len / seg_len.sum())
            if not feasible(kin, t_exec):
                continue
            off = int(rng.integers(2 - WINDOW, k - 2 + 1)) if rng.uniform() >= 0.2 else (k - WINDOW) // 2
            start, end = pts[0], pts[-1]
        else:
            k, t_exec, kin, start, end = 0, 0.0, None, centre, centre
            off = int(rng.integers(1 - WINDOW - 15, 15))
        t = (off + np.arange(WINDOW)) / RATE
        need_b = -HOVER - t[0] + 1 / RATE
        need_a = t[-1] - (t_exec + HOVER) + 1 / RATE
        wb = walk(rng, start, need_b, True) if need_b > 0 else None
        if wb is not None and not feasible(*wb):
            continue
        wa = walk(rng, end, need_a, False) if need_a > 0 else None
        if wa is not None and not feasible(*wa):
            continue
        pos, acc = np.tile(start, (WINDOW, 1)), np.zeros((WINDOW, 3))
        m = t < -HOVER
        if m.any():
            d = compute_trajectory_derivatives(wb[0], t[m] + HOVER + wb[1], 3)
            pos[m], acc[m] = d[0], d[2]
        m = (t >= 0) & (np.arange(WINDOW) + off < k)
        if m.any():
            d = compute_trajectory_derivatives(kin, t[m], 3)
            pos[m], acc[m] = d[0], d[2]
        m = t >= t_exec
        pos[m] = end
        m = t >= t_exec + HOVER
        if m.any():
            d = compute_trajectory_derivatives(wa[0], t[m] - t_exec - HOVER, 3)
            pos[m], acc[m] = d[0], d[2]
        if (pos[:, 2] < 0.2).any():
            continue
        r6 = attitude(acc, yaw)
        dist = np.linalg.norm(pos, axis=1, keepdims=True)
        los = pos / dist
        e1 = np.cross(los, np.array([1.0, 0.0, 0.0]))
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(los, e1)
        nz = rng.normal(size=(WINDOW, 3))
        obs = pos + los * (0.005 + 0.015 * dist) * nz[:, :1] + (0.002 + 0.004 * dist) * (e1 * nz[:, 1:2] + e2 * nz[:, 2:3])
        out = rng.uniform(size=WINDOW) < 0.002
        obs[out] += rng.normal(size=(int(out.sum()), 3)) * 0.05 * dist[out]
        rot_noise = rng.normal(size=(WINDOW, 6)) * np.radians(2.0 + 0.5 * dist)  # small-angle perturbation
        r6 = r6 + rot_noise * 0.5
        drop = np.flatnonzero(rng.uniform(size=WINDOW) < 0.01)
        for i in drop[drop > 0]:
            obs[i], r6[i] = obs[i - 1], r6[i - 1]
        seg = np.where((np.arange(WINDOW) + off >= 0) & (np.arange(WINDOW) + off < k), cls, 0).astype(np.uint8)
        snr = np.nan
        if cls > 0:
            sel = seg == cls
            snr = diameter(pos[sel]) / max(diameter(obs[sel]), 1e-12)
            if snr < 0.1:
                continue
        return {"poses": np.concatenate([obs, r6], 1).astype(np.float32), "seg": seg, "class": cls, "snr": snr}
    return None


def python_rate(n: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(n):
        assert sample(rng) is not None
    return n / (time.perf_counter() - t0)


# ------------------------------------------------------------------ rust


def rust_rate(n: int, threads: int | None) -> tuple[float, str]:
    binary = ROOT / "target" / "release" / "swarmsign"
    text = (ROOT / "configs" / "dataset" / "train.toml").read_text()
    text = re.sub(r"(?m)^samples = \d+", f"samples = {n}", text)
    if binary.exists() and "dataset" in subprocess.run([str(binary), "--help"], capture_output=True, text=True).stdout:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = Path(tmp) / "bench.toml"
            cfg.write_text(text)
            cmd = [str(binary), "dataset", "--config", str(cfg), "--out", str(Path(tmp) / "out")]
            if threads:
                cmd += ["--threads", str(threads)]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            return n / (time.perf_counter() - t0), "swarmsign dataset (binary, incl. shard writing)"
    env = dict(os.environ, SWARMSIGN_BENCH_SAMPLES=str(n))
    if threads:
        env["RAYON_NUM_THREADS"] = str(threads)
    out = subprocess.run(
        ["cargo", "test", "--release", "--test", "dataset", "--", "--ignored", "--nocapture", "speed"],
        cwd=ROOT, env=env, check=True, capture_output=True, text=True,
    ).stdout
    m = re.search(r"samples/s: (\d+)", out)
    if not m:
        sys.exit(f"could not parse the Rust speed output:\n{out}")
    return float(m.group(1)), "cargo test --release --test dataset -- --ignored speed (in memory)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--python-samples", type=int, default=200)
    ap.add_argument("--rust-samples", type=int, default=20000)
    ap.add_argument("--threads", type=int, default=None, help="Rust threads (default: all cores)")
    args = ap.parse_args()
    rust, how = rust_rate(args.rust_samples, args.threads)
    py = python_rate(args.python_samples, 1)
    cores = os.cpu_count()
    print(f"rust   : {rust:10.1f} samples/s  ({how}, {args.rust_samples} samples, {args.threads or cores} threads)")
    print(f"python : {py:10.1f} samples/s  (numpy + minsnap-trajectories, 1 process, {args.python_samples} samples)")
    print(f"ratio  : {rust / py:10.1f}x   (rust on {args.threads or cores} threads / python on 1; per core: {rust / py / (args.threads or cores):.1f}x)")
    print(f"train set (100,000 samples) in Rust: {100000 / rust:.0f} s")


if __name__ == "__main__":
    main()
