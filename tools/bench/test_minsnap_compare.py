"""Tests for minsnap_compare.py on a tiny fixture (run: .venv/bin/python -m pytest tools/bench -q).

The fixture's rust_snap_cost values are not from Rust: they are the exact optimum of the same
problem, solved here independently as a dense KKT system (full coefficient space, explicit
equality constraints, Q built by Gauss-Legendre quadrature rather than the closed form the script
uses), so the test also cross-checks the script's cost formula.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import minsnap_compare as mc  # noqa: E402

FIXTURE = HERE / "fixtures" / "minsnap_cases.json"
N_CFS = mc.DEGREE + 1


# ---------------------------------------------------------------- independent exact solver


def monomial_row(tau: float, order: int) -> np.ndarray:
    """Row r with r @ c = d^order/dtau^order sum_j c_j tau^j."""
    row = np.zeros(N_CFS)
    for j in range(order, N_CFS):
        row[j] = np.prod(np.arange(j - order + 1, j + 1)) * tau ** (j - order)
    return row


def quadrature_gram(duration: float) -> np.ndarray:
    """integral_0^T snap(t)^2 dt as c^T Q c, via 8-point Gauss-Legendre (exact up to degree 15)."""
    x, w = np.polynomial.legendre.leggauss(8)
    t = 0.5 * duration * (x + 1.0)
    rows = np.array([monomial_row(ti, 4) for ti in t])  # snap at nodes, per coefficient
    return rows.T @ (0.5 * duration * w[:, None] * rows)


def kkt_min_snap(points, segment_times, max_order: int = 3) -> tuple[np.ndarray, float]:
    """Exact min-snap: minimise sum c^T Q c s.t. A c = b, per axis via KKT.

    max_order=3 is the Rust problem (rest-to-rest and continuity up to jerk); max_order=2 is the
    relaxed problem the package's defaults solve (C2, end jerk free).
    """
    orders = range(1, max_order + 1)
    pts = np.asarray(points, dtype=float)
    ts = np.asarray(segment_times, dtype=float)
    n = len(ts)
    nv = n * N_CFS
    q = np.zeros((nv, nv))
    for i, T in enumerate(ts):
        q[i * N_CFS:(i + 1) * N_CFS, i * N_CFS:(i + 1) * N_CFS] = quadrature_gram(T)

    def block(i, tau, order):
        row = np.zeros(nv)
        row[i * N_CFS:(i + 1) * N_CFS] = monomial_row(tau, order)
        return row

    rows, rhs_idx = [], []  # rhs_idx: waypoint index for position rows, None for zero rows
    for i, T in enumerate(ts):  # each piece starts and ends on its waypoints
        rows += [block(i, 0.0, 0), block(i, T, 0)]
        rhs_idx += [i, i + 1]
    for r in orders:  # rest at both ends
        rows += [block(0, 0.0, r), block(n - 1, ts[-1], r)]
        rhs_idx += [None, None]
    for i in range(n - 1):  # continuity of velocity, acceleration, jerk
        for r in orders:
            rows.append(block(i, ts[i], r) - block(i + 1, 0.0, r))
            rhs_idx.append(None)
    a = np.array(rows)
    m = len(rows)
    kkt = np.block([[2 * q, a.T], [a, np.zeros((m, m))]])

    coeffs = np.zeros((n, N_CFS, 3))
    cost = 0.0
    for d in range(3):
        b = np.array([0.0 if k is None else pts[k, d] for k in rhs_idx])
        sol = np.linalg.solve(kkt, np.concatenate([np.zeros(nv), b]))
        c = sol[:nv]
        cost += float(c @ q @ c)
        coeffs[:, :, d] = c.reshape(n, N_CFS)
    return coeffs, cost


# ---------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def data():
    return mc.load_cases(FIXTURE)


@pytest.fixture(scope="module")
def result(data):
    return mc.compare(data, repeats=3)


# ---------------------------------------------------------------- tests


def test_cost_of_known_polynomial_matches_analytic():
    # Piece 0: x = t^5, y = t^4 on [0, 2]: snap x = 120 t, y = 24 -> 14400 T^3/3 + 576 T.
    # Piece 1: z = 3 t^8 on [0, 0.5]: snap = 5040 t^4 -> 5040^2 T^9 / 9.
    coeffs = np.zeros((2, N_CFS, 3))
    coeffs[0, 5, 0] = 1.0
    coeffs[0, 4, 1] = 1.0
    coeffs[1, 8, 2] = 3.0
    durations = np.array([2.0, 0.5])
    traj = mc.PiecewisePolynomialTrajectory(np.array([0.0, 2.0, 2.5]), durations, coeffs)
    expected = 14400 * 8 / 3 + 576 * 2 + 5040.0**2 * 0.5**9 / 9
    assert mc.snap_cost(traj) == pytest.approx(expected, rel=1e-12)


def test_fixture_rust_costs_are_the_exact_optimum(data):
    for case in data["cases"]:
        coeffs, cost = kkt_min_snap(case["waypoints"], case["segment_times"])
        assert cost == pytest.approx(case["rust_snap_cost"], rel=1e-9), case["shape"]
        # The script's closed-form cost agrees with the quadrature Q on the same coefficients.
        traj = mc.PiecewisePolynomialTrajectory(
            mc.waypoint_times(case["segment_times"]), np.asarray(case["segment_times"], float), coeffs
        )
        assert mc.snap_cost(traj) == pytest.approx(cost, rel=1e-9)
        # And the KKT solution itself satisfies every condition the Rust problem states.
        res = mc.boundary_residuals(traj, case["waypoints"])
        assert mc.same_problem_failures(res, 3) == [], case["shape"]


def test_package_passes_through_waypoints(result):
    for row in result["rows"]:
        assert row["failures"] == [], row["shape"]
        for variant in mc.VARIANTS:
            assert row[variant]["residuals"]["waypoints"] <= mc.REL_TOL


def test_exact_cost_not_above_package_cost(data, result):
    # Each package variant is compared with the exact optimum of the problem it actually solves:
    # "best" solves the Rust problem (C3, rest-to-rest); "default" drops jerk continuity and end
    # jerk, a relaxation, so only the relaxed optimum bounds it (it may undercut the C3 optimum).
    for case, row in zip(data["cases"], result["rows"]):
        for variant, (_, max_order) in mc.VARIANTS.items():
            _, exact = kkt_min_snap(case["waypoints"], case["segment_times"], max_order)
            assert exact <= row[variant]["snap_cost"] * (1 + 1e-9), (case["shape"], variant)
        assert not row["rust_not_optimal"]


def test_default_variant_really_leaves_jerk_free(result):
    # Why the default row is not the same problem: its jerk jumps and is non-zero at the ends.
    for row in result["rows"]:
        res = row["default"]["residuals"]
        assert max(res["jump_3"], res["end_3"]) > 1e-3, row["shape"]


def test_main_writes_json_and_exits_zero(tmp_path, capsys):
    out = tmp_path / "table.json"
    assert mc.main(["--cases", str(FIXTURE), "--repeats", "2", "--json", str(out)]) == 0
    table = json.loads(out.read_text())
    assert [r["shape"] for r in table["rows"]] == ["square", "line"]
    assert "square" in capsys.readouterr().out


def test_main_fails_when_package_misses_a_waypoint(monkeypatch, tmp_path):
    # Shift every package trajectory by 1 m: the same-problem check must catch it.
    real = mc.solve_package

    def shifted(case, variant, algorithm="closed-form"):
        t_ref, durations, coeffs = real(case, variant, algorithm)
        coeffs = coeffs.copy()
        coeffs[:, 0, 0] += 1.0
        return mc.PiecewisePolynomialTrajectory(t_ref, durations, coeffs)

    monkeypatch.setattr(mc, "solve_package", shifted)
    assert mc.main(["--cases", str(FIXTURE), "--repeats", "1"]) == 1
