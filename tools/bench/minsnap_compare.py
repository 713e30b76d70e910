"""Compare swarmsign's exact minimum-snap solver with the PyPI package `minsnap-trajectories`.

The Rust side (`swarmsign bench-minsnap --out FILE.json [--repeats N]`) writes one case per shape:
waypoints (K points), segment times (K-1, seconds), the median wall time of one Rust solve and the
exact snap cost of the Rust trajectory. This script solves the same waypoints with the same segment
times with `minsnap_trajectories.generate_trajectory` (degree 8, rest-to-rest) in two variants:

  default  package defaults, as the paper used it: num_continuous_orders=3, i.e. continuity of
           position, velocity, acceleration (C2); the package pins velocity and acceleration to
           zero at the first and last waypoint; end jerk is left free (the package cannot pin
           jerk unless num_continuous_orders >= 4). That is a relaxation of the Rust problem, so
           its cost can come out BELOW the exact optimum; the table says how far its jerk is off.
  best     num_continuous_orders=4: continuity up to jerk (C3), and jerk pinned to zero at both
           ends - the same problem the Rust solver solves. Higher orders would add continuity the
           Rust problem does not demand, so 4 is the package's best matching option.

For both it reports the median solve time (time.perf_counter, one warm-up, N repeats) and the
snap cost, computed EXACTLY from the package's polynomial coefficients (closed-form integral of
the squared 4th derivative per piece; no quadrature). It also checks that the package trajectory
passes through every waypoint at the segment boundaries (1e-6 relative), plus the continuity and
end conditions each variant promises; any failure makes the exit status 1.

How to run (from the repository root, after `bash tools/setup.sh`):

  .venv/bin/python tools/bench/minsnap_compare.py --swarmsign target/release/swarmsign --repeats 50
  .venv/bin/python tools/bench/minsnap_compare.py --cases cases.json --json table.json

Tests: .venv/bin/python -m pytest tools/bench -q
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from importlib.metadata import version
from pathlib import Path

import numpy as np
from minsnap_trajectories import PiecewisePolynomialTrajectory, Waypoint, generate_trajectory

PACKAGE_VERSION = version("minsnap-trajectories")
DEGREE = 8
SNAP = 4
REL_TOL = 1e-6

# Variant name -> (package keyword arguments, highest derivative order the variant keeps
# continuous and pins to zero at both ends).
VARIANTS = {
    "default": ({}, 2),
    "best": ({"num_continuous_orders": 4}, 3),
}


# ---------------------------------------------------------------- input


def load_cases(path: str | Path) -> dict:
    """Read a bench-minsnap JSON file and check it has the fields we rely on."""
    data = json.loads(Path(path).read_text())
    for case in data["cases"]:
        k = len(case["waypoints"])
        if k < 2 or len(case["segment_times"]) != k - 1:
            raise ValueError(f"case {case.get('shape')!r}: need K>=2 waypoints and K-1 segment times")
    return data


def run_swarmsign(binary: str, repeats: int) -> dict:
    """Run the Rust benchmark now, so both solvers are measured on the same machine in one run."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "rust_cases.json"
        subprocess.run([binary, "bench-minsnap", "--out", str(out), "--repeats", str(repeats)], check=True)
        return load_cases(out)


def waypoint_times(segment_times) -> np.ndarray:
    """Absolute waypoint times, starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.asarray(segment_times, dtype=float))])


# ---------------------------------------------------------------- package solve


def make_waypoints(points, segment_times, pin_end_jerk: bool) -> list[Waypoint]:
    """Package waypoints: positions only, plus explicit rest conditions at both ends.

    Velocity/acceleration default to zero at the ends anyway; jerk must be given explicitly and
    is only honoured when num_continuous_orders >= 4 (otherwise the package warns and drops it).
    """
    times = waypoint_times(segment_times)
    pts = np.asarray(points, dtype=float)
    last = len(pts) - 1
    wps = []
    for i, (t, p) in enumerate(zip(times, pts)):
        if i in (0, last):
            zero = np.zeros_like(p)
            jerk = zero if pin_end_jerk else None
            wps.append(Waypoint(time=float(t), position=p, velocity=zero, acceleration=zero, jerk=jerk))
        else:
            wps.append(Waypoint(time=float(t), position=p))
    return wps


def solve_package(case: dict, variant: str, algorithm: str = "closed-form") -> PiecewisePolynomialTrajectory:
    kwargs, max_order = VARIANTS[variant]
    wps = make_waypoints(case["waypoints"], case["segment_times"], pin_end_jerk=max_order >= 3)
    return generate_trajectory(wps, DEGREE, algorithm=algorithm, **kwargs)


def median_time(fn, repeats: int) -> float:
    """Median wall time of fn() over `repeats` calls, after one untimed warm-up call."""
    fn()
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


# ---------------------------------------------------------------- exact cost and evaluation


def derivative_factors(n_cfs: int, order: int) -> np.ndarray:
    """f[j] = j! / (j - order)!  so that d^order/dt^order t^j = f[j] t^(j - order) (0 for j < order)."""
    j = np.arange(n_cfs)
    f = np.ones(n_cfs)
    for m in range(order):
        f *= j - m
    return f


def snap_gram(n_cfs: int, duration: float) -> np.ndarray:
    """Q with c^T Q c = integral_0^T (d^4/dt^4 sum_j c_j t^j)^2 dt, exactly.

    Entry (j, l) = f_j f_l T^(j+l-7) / (j+l-7) for j, l >= 4 (monomials t^(j-4) t^(l-4) integrated).
    """
    f = derivative_factors(n_cfs, SNAP)
    j = np.arange(n_cfs)
    p = (j[:, None] + j[None, :]) - (2 * SNAP - 1)
    q = np.zeros((n_cfs, n_cfs))
    mask = (j[:, None] >= SNAP) & (j[None, :] >= SNAP)
    q[mask] = (np.outer(f, f) * duration ** p.astype(float) / np.where(p > 0, p, 1))[mask]
    return q


def snap_cost(traj: PiecewisePolynomialTrajectory) -> float:
    """Exact integral of |snap|^2 over the whole trajectory, summed over axes.

    The package stores coefficients[i, j, d] of piece i in local time tau = t - time_reference[i],
    tau in [0, durations[i]]; that is the parameterisation snap_gram integrates.
    """
    _, durations, coeffs = traj
    n_cfs = coeffs.shape[1]
    total = 0.0
    for c, duration in zip(coeffs, durations):
        q = snap_gram(n_cfs, float(duration))
        total += float(np.einsum("jd,jl,ld->", c, q, c))
    return total


def eval_piece(c: np.ndarray, tau: float, order: int) -> np.ndarray:
    """d^order/dtau^order of one piece (coefficients shape (n_cfs, dim)) at local time tau."""
    n_cfs = c.shape[0]
    f = derivative_factors(n_cfs, order)
    powers = np.array([tau ** (j - order) if j >= order else 0.0 for j in range(n_cfs)])
    return (f * powers) @ c


# ---------------------------------------------------------------- same-problem check


def boundary_residuals(traj: PiecewisePolynomialTrajectory, points, max_order: int = 3) -> dict:
    """Relative residuals at the segment boundaries.

    waypoints: max |p(t_k) - w_k| from both pieces meeting at w_k, over the waypoint extent.
    jump_r:    max jump of derivative r between adjacent pieces (r = 1..max_order).
    end_r:     max |derivative r| at the first and last waypoint (rest-to-rest wants 0).
    Derivative residuals are scaled by max(1, largest |derivative r| seen at the boundaries).
    """
    _, durations, coeffs = traj
    pts = np.asarray(points, dtype=float)
    n = len(durations)
    scale = max(float(np.abs(pts).max()), 1e-12)

    # Position from both sides of every boundary: piece i starts at w_i and ends at w_{i+1}.
    pos_err = 0.0
    for i in range(n):
        pos_err = max(pos_err, float(np.abs(eval_piece(coeffs[i], 0.0, 0) - pts[i]).max()))
        pos_err = max(pos_err, float(np.abs(eval_piece(coeffs[i], durations[i], 0) - pts[i + 1]).max()))
    out = {"waypoints": pos_err / scale}

    for r in range(1, max_order + 1):
        starts = [eval_piece(coeffs[i], 0.0, r) for i in range(n)]
        ends = [eval_piece(coeffs[i], durations[i], r) for i in range(n)]
        d_scale = max(1.0, max(float(np.abs(v).max()) for v in starts + ends))
        jumps = [float(np.abs(ends[i] - starts[i + 1]).max()) for i in range(n - 1)]
        out[f"jump_{r}"] = max(jumps, default=0.0) / d_scale
        out[f"end_{r}"] = max(float(np.abs(starts[0]).max()), float(np.abs(ends[-1]).max())) / d_scale
    return out


def same_problem_failures(residuals: dict, max_order: int) -> list[str]:
    """Checks the variant promises: waypoints always, continuity/rest up to its max_order."""
    keys = ["waypoints"] + [f"{kind}_{r}" for r in range(1, max_order + 1) for kind in ("jump", "end")]
    return [f"{k}={residuals[k]:.2e}" for k in keys if not residuals[k] <= REL_TOL]


# ---------------------------------------------------------------- comparison


def compare_case(case: dict, repeats: int, algorithm: str = "closed-form") -> dict:
    """One table row: package timings, exact package costs and checks for every variant."""
    row = {
        "shape": case["shape"],
        "n_waypoints": len(case["waypoints"]),
        "rust_solve_s": float(case["rust_solve_s"]),
        "rust_snap_cost": float(case["rust_snap_cost"]),
        "failures": [],
    }
    for variant, (_, max_order) in VARIANTS.items():
        with warnings.catch_warnings():
            # Singular-Hessian fallbacks etc. would otherwise spam every timed repeat.
            warnings.simplefilter("ignore")
            traj = solve_package(case, variant, algorithm)
            solve_s = median_time(lambda: solve_package(case, variant, algorithm), repeats)
        cost = snap_cost(traj)
        residuals = boundary_residuals(traj, case["waypoints"])
        row[variant] = {
            "solve_s": solve_s,
            "speed_ratio": solve_s / row["rust_solve_s"],
            "snap_cost": cost,
            "cost_ratio": cost / row["rust_snap_cost"],
            "residuals": residuals,
        }
        row["failures"] += [f"{variant}: {f}" for f in same_problem_failures(residuals, max_order)]
    # The package solves the same problem in "best"; it must not beat an exact optimum.
    row["rust_not_optimal"] = row["best"]["snap_cost"] < row["rust_snap_cost"] * (1 - 1e-6)
    # "default" keeps only C2 and leaves end jerk free: a relaxed problem, so its cost can be below
    # the exact C3 optimum. Record how far from the Rust problem it actually is.
    res = row["default"]["residuals"]
    row["default_jerk_violation"] = max(res["jump_3"], res["end_3"])
    return row


def compare(data: dict, repeats: int, algorithm: str = "closed-form") -> dict:
    return {
        "generator": data.get("generator"),
        "package": f"minsnap-trajectories {PACKAGE_VERSION}, generate_trajectory(degree={DEGREE}, algorithm={algorithm!r})",
        "package_cost_method": "exact, from polynomial coefficients",
        "repeats": repeats,
        "rows": [compare_case(case, repeats, algorithm) for case in data["cases"]],
    }


def format_table(result: dict) -> str:
    head = (
        f"{'shape':<12}{'K':>4}{'rust us':>10}{'pkg ms':>10}{'pkg ms':>10}{'speed x':>10}{'speed x':>10}"
        f"{'rust cost':>13}{'pkg cost':>13}{'pkg cost':>13}{'cost/rust':>11}{'cost/rust':>11}"
    )
    sub = f"{'':<16}{'':>10}{'default':>10}{'best':>10}{'default':>10}{'best':>10}{'':>13}" + "".join(
        f"{v:>13}" for v in ("default", "best")
    ) + f"{'default':>11}{'best':>11}"
    lines = [head, sub]
    for r in result["rows"]:
        d, b = r["default"], r["best"]
        lines.append(
            f"{r['shape']:<12}{r['n_waypoints']:>4}{r['rust_solve_s'] * 1e6:>10.2f}"
            f"{d['solve_s'] * 1e3:>10.3f}{b['solve_s'] * 1e3:>10.3f}{d['speed_ratio']:>10.0f}{b['speed_ratio']:>10.0f}"
            f"{r['rust_snap_cost']:>13.6g}{d['snap_cost']:>13.6g}{b['snap_cost']:>13.6g}"
            f"{d['cost_ratio']:>11.4f}{b['cost_ratio']:>11.4f}"
        )
    lines += [
        "speed x = package time / rust time. cost = exact integral of |snap|^2 over the duration, sum of x,y,z",
        "  (package cost computed exactly from its polynomial coefficients).",
        "best    = num_continuous_orders=4, end jerk 0: the same problem as Rust (C3, rest-to-rest).",
        "default = package defaults: C2 only, end jerk free - a RELAXED problem, so its cost may be below",
        "  the exact C3 optimum; max relative jerk jump/end jerk per shape: "
        + ", ".join(f"{r['shape']} {r['default_jerk_violation']:.2g}" for r in result["rows"]),
    ]
    for r in result["rows"]:
        for f in r["failures"]:
            lines.append(f"FAIL same-problem check, {r['shape']}: {f}")
        if r["rust_not_optimal"]:
            lines.append(f"WARNING {r['shape']}: package 'best' cost is below rust_snap_cost - Rust is not optimal")
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=(
            "Compare swarmsign's exact minimum-snap solver with minsnap-trajectories (degree 8,\n"
            "rest-to-rest) on the cases of `swarmsign bench-minsnap`. Prints, per shape, the Rust time\n"
            "(us), package time (ms), speed ratio (package/Rust), the exact snap costs and the cost\n"
            "ratio package/Rust, for the package defaults (C2, end jerk free) and its C3 option\n"
            "(num_continuous_orders=4, the same problem as Rust).\n"
            "Exit status 1 if a package trajectory misses a waypoint (1e-6 relative) or breaks the\n"
            "continuity/end conditions its variant promises."
        ),
        epilog="How to run" + __doc__.split("How to run", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--cases", metavar="FILE.json", help="output of `swarmsign bench-minsnap --out FILE.json`")
    src.add_argument("--swarmsign", metavar="BINARY", help="swarmsign binary; runs bench-minsnap itself")
    p.add_argument("--repeats", type=int, default=20, help="timed repeats per solve, median taken (default 20)")
    p.add_argument(
        "--algorithm",
        choices=("closed-form", "constrained"),
        default="closed-form",
        help="package solver: closed-form (its default, Bry & Roy) or constrained (SLSQP QP)",
    )
    p.add_argument("--json", metavar="OUT", help="also write the table (with residuals) as JSON")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    data = load_cases(args.cases) if args.cases else run_swarmsign(args.swarmsign, args.repeats)
    result = compare(data, args.repeats, args.algorithm)
    print(format_table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 1 if any(r["failures"] for r in result["rows"]) else 0


if __name__ == "__main__":
    sys.exit(main())
