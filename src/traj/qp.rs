//! Minimum snap with inequality constraints, solved as a conic QP with Clarabel.
//!
//! Used when the unconstrained optimum leaves the fence or exceeds the speed limit. The
//! constraints are placed on Bernstein control points, which makes them rigorous over the whole
//! duration (the path lies in the convex hull of its control points, and a ball or a halfspace is
//! convex) while keeping their number small: 9 position points × halfspaces and 8 velocity points
//! × one second-order cone per sub-interval of a piece.
//!
//! Variables are the coefficients of each piece in unit time, `q_i(s) = p_i(s T_i)`, s ∈ [0, 1],
//! which keeps the problem well scaled whatever the segment times.
#![allow(non_snake_case)] // P, A, b as in Clarabel's problem statement.
#![allow(clippy::needless_range_loop)] // Index loops mirror the constraint equations.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Point3, Vector3};

use super::minsnap::{validate, MinSnapError};
use super::poly::{falling_factorial, power_to_bernstein, Piece, PiecewisePoly, DEGREE, NCOEF};

/// Inequalities for the constrained solve.
#[derive(Debug, Clone, Default)]
pub struct Constraints {
    /// Halfspaces `a · p ≤ b` that every position must satisfy (a convex fence shrunk by its
    /// margin).
    pub halfspaces: Vec<(Vector3<f64>, f64)>,
    /// Speed bound (m/s).
    pub speed_max: Option<f64>,
    /// Sub-intervals per piece on which control points are constrained (0 means 4). More is
    /// less conservative: the hull of a shorter interval hugs the path closer.
    pub subdivisions: usize,
}

/// Outcome of the constrained solve.
#[derive(Debug, Clone)]
pub enum QpOutcome {
    /// Solved: the trajectory meets every constraint over its whole duration.
    Solved {
        /// The trajectory.
        trajectory: PiecewisePoly,
        /// Its snap cost.
        snap_cost: f64,
        /// Interior-point iterations.
        iterations: u32,
    },
    /// No trajectory with these waypoints and times meets the constraints (or the solver gave up).
    Failed(String),
}

/// Errors before the solver runs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QpError {
    /// The waypoints or times are invalid.
    #[error(transparent)]
    Input(#[from] MinSnapError),
    /// Clarabel refused the problem data.
    #[error("the QP solver refused the problem: {0}")]
    Solver(String),
}

/// Sparse matrix assembly in triplets (Clarabel adds repeated entries).
#[derive(Default)]
struct Triplets {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}
impl Triplets {
    fn push(&mut self, r: usize, c: usize, v: f64) {
        if v != 0.0 {
            self.rows.push(r);
            self.cols.push(c);
            self.vals.push(v);
        }
    }
    fn build(self, m: usize, n: usize) -> CscMatrix<f64> {
        CscMatrix::new_from_triplets(m, n, self.rows, self.cols, self.vals)
    }
}

/// Index of coefficient `k` of `axis` in piece `i`.
fn var(i: usize, axis: usize, k: usize) -> usize {
    (i * 3 + axis) * NCOEF + k
}

/// Minimum snap through `waypoints` with segment `times` (rest to rest, C3) subject to
/// `constraints`.
pub fn solve_constrained(
    waypoints: &[Point3<f64>],
    times: &[f64],
    constraints: &Constraints,
) -> Result<QpOutcome, QpError> {
    validate(waypoints, times)?;
    let m = times.len();
    let n = 3 * NCOEF * m;

    // Cost ½ xᵀ P x with P = 2 Σ T_i⁻⁷ Q₁ (upper triangle only: Clarabel reads no more).
    let mut p = Triplets::default();
    for (i, &t) in times.iter().enumerate() {
        let w = 2.0 / t.powi(7);
        for axis in 0..3 {
            for k in 4..NCOEF {
                for l in k..NCOEF {
                    let q = falling_factorial(k, 4) * falling_factorial(l, 4) / (k + l - 7) as f64;
                    p.push(var(i, axis, k), var(i, axis, l), w * q);
                }
            }
        }
    }

    let mut a = Triplets::default();
    let mut b = Vec::new();
    // Equalities, per axis: positions, continuity of orders 1..3, rest at both ends.
    for axis in 0..3 {
        for i in 0..m {
            a.push(b.len(), var(i, axis, 0), 1.0);
            b.push(waypoints[i][axis]);
            let row = b.len();
            for k in 0..NCOEF {
                a.push(row, var(i, axis, k), 1.0);
            }
            b.push(waypoints[i + 1][axis]);
        }
        for r in 1..4 {
            // p^(r) at the end of piece i equals p^(r) at the start of piece i+1; in unit time
            // p^(r) = q^(r) / T^r.
            for i in 0..m - 1 {
                let row = b.len();
                for k in r..NCOEF {
                    a.push(
                        row,
                        var(i, axis, k),
                        falling_factorial(k, r) / times[i].powi(r as i32),
                    );
                }
                a.push(
                    row,
                    var(i + 1, axis, r),
                    -falling_factorial(r, r) / times[i + 1].powi(r as i32),
                );
                b.push(0.0);
            }
            a.push(b.len(), var(0, axis, r), 1.0);
            b.push(0.0);
            let row = b.len();
            for k in r..NCOEF {
                a.push(row, var(m - 1, axis, k), falling_factorial(k, r));
            }
            b.push(0.0);
        }
    }
    let n_eq = b.len();
    let mut cones = vec![SupportedConeT::ZeroConeT(n_eq)];
    let splits = if constraints.subdivisions == 0 {
        4
    } else {
        constraints.subdivisions
    };
    let intervals: Vec<(f64, f64)> = (0..splits)
        .map(|k| (k as f64 / splits as f64, (k + 1) as f64 / splits as f64))
        .collect();
    let pos_maps: Vec<Vec<Vec<f64>>> = intervals
        .iter()
        .map(|&(a, b)| power_to_bernstein(DEGREE, a, b))
        .collect();
    let vel_maps: Vec<Vec<Vec<f64>>> = intervals
        .iter()
        .map(|&(a, b)| power_to_bernstein(DEGREE - 1, a, b))
        .collect();

    // Halfspaces on the position control points: a·β ≤ b, i.e. A x + s = b with s ≥ 0.
    for (normal, offset) in &constraints.halfspaces {
        for i in 0..m {
            for map in &pos_maps {
                for weights in map {
                    let row = b.len();
                    for (k, w) in weights.iter().enumerate() {
                        for axis in 0..3 {
                            a.push(row, var(i, axis, k), normal[axis] * w);
                        }
                    }
                    b.push(*offset);
                }
            }
        }
    }
    let n_half = b.len() - n_eq;
    if n_half > 0 {
        cones.push(SupportedConeT::NonnegativeConeT(n_half));
    }

    // Speed: every velocity control point in the ball of radius v_max: (v_max, β'_j) ∈ SOC.
    if let Some(v_max) = constraints.speed_max {
        for (i, &t) in times.iter().enumerate() {
            for weights in vel_maps.iter().flatten() {
                b.push(v_max);
                for axis in 0..3 {
                    let row = b.len();
                    // q' has coefficients (k+1) c_{k+1}; p' = q' / T.
                    for (k, w) in weights.iter().enumerate() {
                        a.push(row, var(i, axis, k + 1), -w * (k + 1) as f64 / t);
                    }
                    b.push(0.0);
                }
                cones.push(SupportedConeT::SecondOrderConeT(4));
            }
        }
    }

    let rows = b.len();
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .map_err(|e| QpError::Solver(e.to_string()))?;
    let mut solver = DefaultSolver::new(
        &p.build(n, n),
        &vec![0.0; n],
        &a.build(rows, n),
        &b,
        &cones,
        settings,
    )
    .map_err(|e| QpError::Solver(e.to_string()))?;
    solver.solve();
    let sol = &solver.solution;
    match sol.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let trajectory = pieces_from_unit_coeffs(&sol.x, times);
            // Interior-point methods can report success on an infeasible problem that they
            // "solved" to a loose tolerance: trust only a solution that meets the equalities.
            let residual = equality_residual(&trajectory, waypoints);
            if residual > 1e-6 {
                return Ok(QpOutcome::Failed(format!(
                    "solver returned a solution that misses the waypoints by {residual:.2e} m"
                )));
            }
            let snap_cost = trajectory.snap_cost();
            Ok(QpOutcome::Solved {
                trajectory,
                snap_cost,
                iterations: sol.iterations,
            })
        }
        status => Ok(QpOutcome::Failed(format!("{status:?}"))),
    }
}

/// Largest miss of a waypoint or of continuity (orders 0..3) at any knot, relative to the
/// waypoints' scale.
fn equality_residual(traj: &PiecewisePoly, waypoints: &[Point3<f64>]) -> f64 {
    let pieces = traj.pieces();
    let scale = waypoints
        .iter()
        .map(|w| w.coords.norm())
        .fold(1.0, f64::max);
    let mut worst: f64 = 0.0;
    for (i, piece) in pieces.iter().enumerate() {
        worst = worst.max((piece.eval(0.0, 0) - waypoints[i].coords).norm());
        worst = worst.max((piece.eval(piece.duration, 0) - waypoints[i + 1].coords).norm());
        if let Some(next) = pieces.get(i + 1) {
            for r in 1..4 {
                worst = worst.max((piece.eval(piece.duration, r) - next.eval(0.0, r)).norm());
            }
        }
    }
    worst / scale
}

fn pieces_from_unit_coeffs(x: &[f64], times: &[f64]) -> PiecewisePoly {
    let pieces = times
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let mut coeffs = [[0.0; NCOEF]; 3];
            for (axis, row) in coeffs.iter_mut().enumerate() {
                let mut tk = 1.0;
                for (k, c) in row.iter_mut().enumerate() {
                    *c = x[var(i, axis, k)] / tk;
                    tk *= t;
                }
            }
            Piece {
                duration: t,
                coeffs,
            }
        })
        .collect();
    PiecewisePoly::new(pieces)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traj::minsnap;

    fn square() -> (Vec<Point3<f64>>, Vec<f64>) {
        let w = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(1.0, 1.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 0.0),
        ];
        (w, vec![1.0; 4])
    }

    #[test]
    fn unconstrained_qp_matches_exact_solver() {
        let (w, t) = square();
        let exact = minsnap::solve(&w, &t).unwrap();
        let QpOutcome::Solved {
            trajectory,
            snap_cost,
            ..
        } = solve_constrained(&w, &t, &Constraints::default()).unwrap()
        else {
            panic!("solvable")
        };
        assert!((snap_cost - exact.snap_cost()).abs() < 1e-5 * exact.snap_cost());
        for k in 0..=40 {
            let tt = 0.1 * k as f64;
            assert!((trajectory.eval(tt, 0) - exact.eval(tt, 0)).norm() < 1e-5);
        }
    }

    #[test]
    fn halfspaces_and_speed_hold_over_the_whole_duration() {
        let (w, t) = square();
        let exact = minsnap::solve(&w, &t).unwrap();
        // The unconstrained square overshoots x = 1 between corners; forbid it.
        let overshoot = (0..=400)
            .map(|k| exact.eval(k as f64 * 0.01, 0).x)
            .fold(f64::MIN, f64::max);
        assert!(overshoot > 1.0 + 1e-3, "test premise: {overshoot}");
        let peak_speed = (0..=400)
            .map(|k| exact.eval(k as f64 * 0.01, 1).norm())
            .fold(0.0, f64::max);
        let c = Constraints {
            halfspaces: vec![(Vector3::x(), 1.0), (-Vector3::x(), 0.0)],
            speed_max: Some(0.95 * peak_speed),
            subdivisions: 4,
        };
        let outcome = solve_constrained(&w, &t, &c).unwrap();
        let QpOutcome::Solved {
            trajectory,
            snap_cost,
            ..
        } = outcome
        else {
            panic!("feasible: {outcome:?}")
        };
        assert!(snap_cost >= exact.snap_cost());
        for k in 0..=4000 {
            let tt = k as f64 * 0.001;
            let p = trajectory.eval(tt, 0);
            assert!(p.x <= 1.0 + 1e-6 && p.x >= -1e-6, "t={tt}: {p}");
            assert!(trajectory.eval(tt, 1).norm() <= c.speed_max.unwrap_or(f64::INFINITY) + 1e-6);
        }
        for (i, wp) in w.iter().enumerate() {
            assert!((trajectory.eval(trajectory.knots()[i], 0) - wp.coords).norm() < 1e-6);
        }
    }

    #[test]
    fn impossible_constraints_are_reported() {
        let (w, t) = square();
        // A waypoint at x = 1 cannot satisfy x <= 0.5.
        let c = Constraints {
            halfspaces: vec![(Vector3::x(), 0.5)],
            ..Constraints::default()
        };
        let outcome = solve_constrained(&w, &t, &c).unwrap();
        assert!(matches!(outcome, QpOutcome::Failed(_)), "{outcome:?}");
    }
}
