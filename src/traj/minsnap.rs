//! Exact minimum-snap trajectories through waypoints, degree 8, C3 at interior waypoints, rest to
//! rest.
//!
//! Problem: minimise `Σ_i ∫_0^{T_i} |p_i''''(τ)|² dτ` subject to `p_i(0) = w_i`, `p_i(T_i) = w_{i+1}`,
//! derivatives 1..3 continuous at interior waypoints and zero at both ends.
//!
//! Formulation (condensed, free derivatives; cf. Richter, Bry & Roy 2016, §3, where the unknowns are
//! the free endpoint derivatives `d_F` and the fixed ones `d_P`). A degree-8 piece has 9
//! coefficients; its 8 endpoint derivatives (orders 0..3 at both ends) fix 8 of them and leave one
//! spare, the leading coefficient. The spare enters only its own piece's cost, so it is eliminated
//! exactly per piece (a Schur complement), leaving an 8×8 cost per piece in the endpoint
//! derivatives. Summed over pieces this is a block-tridiagonal SPD system in the free derivatives
//! (velocity, acceleration, jerk at each interior waypoint: 3×3 blocks), solved by block Cholesky
//! (block Thomas) for x, y and z together. Everything is exact up to rounding: no least-norm fill of
//! spare coefficients, no sampling.

#![allow(clippy::needless_range_loop)] // Index loops mirror the matrix equations.

use std::sync::OnceLock;

use nalgebra::{Matrix3, Point3, SMatrix, SVector};

use super::poly::{falling_factorial, Piece, PiecewisePoly, NCOEF};

type M9 = SMatrix<f64, 9, 9>;
type M8 = SMatrix<f64, 8, 8>;
type V8 = SVector<f64, 8>;
type V9 = SVector<f64, 9>;

/// Why a min-snap problem could not be solved.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MinSnapError {
    /// Fewer than two waypoints.
    #[error("a trajectory needs at least 2 waypoints, got {0}")]
    TooFewWaypoints(usize),
    /// Segment times and waypoints disagree in number.
    #[error("{waypoints} waypoints need {} segment times, got {times}", waypoints - 1)]
    TimeCount {
        /// Waypoints given.
        waypoints: usize,
        /// Segment times given.
        times: usize,
    },
    /// A segment time is not positive and finite.
    #[error("segment time {index} must be a positive number of seconds, got {value}")]
    BadTime {
        /// Index of the segment.
        index: usize,
        /// Its time.
        value: f64,
    },
    /// A waypoint is not finite.
    #[error("waypoint {0} is not finite")]
    BadWaypoint(usize),
    /// The linear system was not positive definite (degenerate input).
    #[error("the minimum-snap system is singular (degenerate segment times?)")]
    Singular,
}

/// Constant matrices of the unit-duration piece.
struct UnitPiece {
    /// Maps `[endpoint derivatives (8); spare]` to power coefficients on s ∈ [0, 1].
    basis: M9,
    /// Snap cost of a unit piece in endpoint derivatives, spare eliminated (8×8).
    reduced_cost: M8,
    /// Optimal spare as a linear function of the endpoint derivatives: `spare = gain · e`.
    spare_gain: SMatrix<f64, 1, 8>,
}

fn unit_piece() -> &'static UnitPiece {
    static UNIT: OnceLock<UnitPiece> = OnceLock::new();
    UNIT.get_or_init(|| {
        // M c = [q(0), q'(0), q''(0), q'''(0), q(1), q'(1), q''(1), q'''(1), c_8].
        let mut m = M9::zeros();
        for r in 0..4 {
            m[(r, r)] = falling_factorial(r, r);
            for k in r..NCOEF {
                m[(4 + r, k)] = falling_factorial(k, r);
            }
        }
        m[(8, 8)] = 1.0;
        let basis = m
            .try_inverse()
            .expect("endpoint map of a degree-8 piece is invertible");
        // Snap Hessian on s ∈ [0, 1]: Q_kl = k!/(k-4)! l!/(l-4)! / (k + l - 7).
        let mut q = M9::zeros();
        for k in 4..NCOEF {
            for l in 4..NCOEF {
                q[(k, l)] = falling_factorial(k, 4) * falling_factorial(l, 4) / (k + l - 7) as f64;
            }
        }
        let h = basis.transpose() * q * basis;
        let h_ee: M8 = h.fixed_view::<8, 8>(0, 0).into();
        let h_es: SVector<f64, 8> = h.fixed_view::<8, 1>(0, 8).into();
        let h_ss = h[(8, 8)];
        UnitPiece {
            basis,
            reduced_cost: h_ee - h_es * h_es.transpose() / h_ss,
            spare_gain: -h_es.transpose() / h_ss,
        }
    })
}

/// `diag(1, T, T², T³, 1, T, T², T³)`: endpoint derivatives from physical to unit time.
fn time_scale(t: f64) -> V8 {
    V8::from_fn(|i, _| t.powi((i % 4) as i32))
}

/// Per-piece cost matrix in physical endpoint derivatives: `T⁻⁷ S H' S` (the cost of
/// `p(τ) = q(τ/T)` is `T⁻⁷` times that of `q`).
fn piece_cost(t: f64) -> M8 {
    let s = time_scale(t);
    let h = unit_piece().reduced_cost;
    M8::from_fn(|i, j| h[(i, j)] * s[i] * s[j]) / t.powi(7)
}

/// Checks the inputs shared by every solver.
pub fn validate(waypoints: &[Point3<f64>], times: &[f64]) -> Result<(), MinSnapError> {
    if waypoints.len() < 2 {
        return Err(MinSnapError::TooFewWaypoints(waypoints.len()));
    }
    if times.len() + 1 != waypoints.len() {
        return Err(MinSnapError::TimeCount {
            waypoints: waypoints.len(),
            times: times.len(),
        });
    }
    if let Some((index, &value)) = times
        .iter()
        .enumerate()
        .find(|(_, t)| !(t.is_finite() && **t > 0.0))
    {
        return Err(MinSnapError::BadTime { index, value });
    }
    if let Some(i) = waypoints
        .iter()
        .position(|w| !w.coords.iter().all(|c| c.is_finite()))
    {
        return Err(MinSnapError::BadWaypoint(i));
    }
    Ok(())
}

/// The exact minimum-snap trajectory through `waypoints` with segment times `times`.
pub fn solve(waypoints: &[Point3<f64>], times: &[f64]) -> Result<PiecewisePoly, MinSnapError> {
    validate(waypoints, times)?;
    let m = times.len();
    let costs: Vec<M8> = times.iter().map(|&t| piece_cost(t)).collect();
    // derivs[j].row(r) = derivative of order r at knot j, columns x, y, z.
    let mut derivs = vec![SMatrix::<f64, 4, 3>::zeros(); m + 1];
    for (d, w) in derivs.iter_mut().zip(waypoints) {
        d.set_row(0, &w.coords.transpose());
    }
    if m > 1 {
        let free = solve_free_derivatives(&costs, &derivs)?;
        for (j, x) in free.into_iter().enumerate() {
            derivs[j + 1].fixed_view_mut::<3, 3>(1, 0).copy_from(&x);
        }
    }
    let pieces = times
        .iter()
        .enumerate()
        .map(|(i, &t)| piece_from_endpoints(t, &derivs[i], &derivs[i + 1]))
        .collect();
    Ok(PiecewisePoly::new(pieces))
}

/// Block-tridiagonal solve for (v, a, j) at the interior knots 1..m-1.
///
/// Piece i's cost `zᵀ G_i z` with `z = [e_i; e_{i+1}]` splits into 4×4 blocks `[[A, B], [Bᵀ, C]]`.
/// Knot j's diagonal block is `C_{j-1} + A_j`, its coupling to knot j+1 is `B_j`. Rows and columns
/// of order 0 (the fixed positions) move to the right-hand side.
fn solve_free_derivatives(
    costs: &[M8],
    derivs: &[SMatrix<f64, 4, 3>],
) -> Result<Vec<Matrix3<f64>>, MinSnapError> {
    let m = costs.len();
    let n = m - 1;
    let block =
        |g: &M8, r: usize, c: usize| -> Matrix3<f64> { g.fixed_view::<3, 3>(r + 1, c + 1).into() };
    // Gradient of the cost w.r.t. knot j's free derivatives from the fixed positions: -rhs.
    let pos = |j: usize| derivs[j].row(0).into_owned();
    let mut diag = Vec::with_capacity(n);
    let mut off = Vec::with_capacity(n.saturating_sub(1));
    let mut rhs = Vec::with_capacity(n);
    for j in 1..m {
        let (left, right) = (&costs[j - 1], &costs[j]);
        diag.push(block(left, 4, 4) + block(right, 0, 0));
        if j + 1 < m {
            off.push(block(right, 0, 4));
        }
        // Fixed positions coupled to knot j: w_{j-1} and w_j through the left piece, w_j and
        // w_{j+1} through the right piece.
        let col = |g: &M8, r: usize, c: usize| -> SVector<f64, 3> {
            g.fixed_view::<3, 1>(r + 1, c).into()
        };
        let b = col(left, 4, 0) * pos(j - 1)
            + col(left, 4, 4) * pos(j)
            + col(right, 0, 0) * pos(j)
            + col(right, 0, 4) * pos(j + 1);
        rhs.push(-b);
    }
    // Forward elimination: D'_j = D_j - E_{j-1}ᵀ D'_{j-1}⁻¹ E_{j-1}.
    let mut factors: Vec<nalgebra::Cholesky<f64, nalgebra::U3>> = Vec::with_capacity(n);
    for j in 0..n {
        if j > 0 {
            let e = off[j - 1];
            let prev = &factors[j - 1];
            let et = e.transpose();
            diag[j] -= et * prev.solve(&e);
            let r_prev = rhs[j - 1];
            rhs[j] -= et * prev.solve(&r_prev);
        }
        factors.push(diag[j].cholesky().ok_or(MinSnapError::Singular)?);
    }
    // Back substitution.
    let mut x = vec![Matrix3::zeros(); n];
    for j in (0..n).rev() {
        let mut r = rhs[j];
        if j + 1 < n {
            r -= off[j] * x[j + 1];
        }
        x[j] = factors[j].solve(&r);
    }
    Ok(x)
}

/// Rebuilds a piece from its endpoint derivatives with the optimal spare coefficient.
fn piece_from_endpoints(t: f64, left: &SMatrix<f64, 4, 3>, right: &SMatrix<f64, 4, 3>) -> Piece {
    let unit = unit_piece();
    let s = time_scale(t);
    let mut coeffs = [[0.0; NCOEF]; 3];
    for (axis, out) in coeffs.iter_mut().enumerate() {
        let e = V8::from_fn(|i, _| {
            let raw = if i < 4 {
                left[(i, axis)]
            } else {
                right[(i - 4, axis)]
            };
            raw * s[i]
        });
        let spare = (unit.spare_gain * e)[0];
        let mut full = V9::zeros();
        full.fixed_rows_mut::<8>(0).copy_from(&e);
        full[8] = spare;
        let unit_coeffs = unit.basis * full;
        // q(s) = Σ c_k s^k with s = τ / T, so p's coefficients are c_k / T^k.
        let mut tk = 1.0;
        for (k, c) in out.iter_mut().enumerate() {
            *c = unit_coeffs[k] / tk;
            tk *= t;
        }
    }
    Piece {
        duration: t,
        coeffs,
    }
}

/// Segment times proportional to the distance between consecutive waypoints, summing to `total`
/// (the paper's allocation).
pub fn proportional_times(waypoints: &[Point3<f64>], total: f64) -> Vec<f64> {
    let lengths: Vec<f64> = waypoints.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let sum: f64 = lengths.iter().sum();
    if sum <= 0.0 {
        return vec![total / lengths.len().max(1) as f64; lengths.len()];
    }
    lengths.iter().map(|l| total * l / sum).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// Brute-force reference: the full coefficient space with every constraint, as one dense KKT
    /// system per axis.
    fn kkt_solve(waypoints: &[Point3<f64>], times: &[f64]) -> PiecewisePoly {
        let m = times.len();
        let nv = NCOEF * m;
        let mut pieces: Vec<Piece> = times
            .iter()
            .map(|&t| Piece {
                duration: t,
                coeffs: [[0.0; NCOEF]; 3],
            })
            .collect();
        for axis in 0..3 {
            let mut q = DMatrix::zeros(nv, nv);
            for (i, &t) in times.iter().enumerate() {
                for k in 4..NCOEF {
                    for l in 4..NCOEF {
                        let e = (k + l - 7) as i32;
                        q[(i * NCOEF + k, i * NCOEF + l)] =
                            falling_factorial(k, 4) * falling_factorial(l, 4) * t.powi(e)
                                / e as f64;
                    }
                }
            }
            let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
            let deriv_row = |seg: usize, tau: f64, r: usize, sign: f64| -> Vec<(usize, f64)> {
                (r..NCOEF)
                    .map(|k| {
                        (
                            seg * NCOEF + k,
                            sign * falling_factorial(k, r) * tau.powi((k - r) as i32),
                        )
                    })
                    .collect()
            };
            for i in 0..m {
                rows.push((deriv_row(i, 0.0, 0, 1.0), waypoints[i][axis]));
                rows.push((deriv_row(i, times[i], 0, 1.0), waypoints[i + 1][axis]));
            }
            for i in 0..m - 1 {
                for r in 1..4 {
                    let mut row = deriv_row(i, times[i], r, 1.0);
                    row.extend(deriv_row(i + 1, 0.0, r, -1.0));
                    rows.push((row, 0.0));
                }
            }
            for r in 1..4 {
                rows.push((deriv_row(0, 0.0, r, 1.0), 0.0));
                rows.push((deriv_row(m - 1, times[m - 1], r, 1.0), 0.0));
            }
            let nc = rows.len();
            let mut kkt = DMatrix::zeros(nv + nc, nv + nc);
            let mut rhs = DVector::zeros(nv + nc);
            kkt.view_mut((0, 0), (nv, nv)).copy_from(&(&q * 2.0));
            for (ci, (row, b)) in rows.iter().enumerate() {
                for &(j, v) in row {
                    kkt[(nv + ci, j)] += v;
                    kkt[(j, nv + ci)] += v;
                }
                rhs[nv + ci] = *b;
            }
            let sol = kkt.lu().solve(&rhs).expect("KKT system solvable");
            for (i, piece) in pieces.iter_mut().enumerate() {
                for k in 0..NCOEF {
                    piece.coeffs[axis][k] = sol[i * NCOEF + k];
                }
            }
        }
        PiecewisePoly::new(pieces)
    }

    fn zigzag(n: usize) -> (Vec<Point3<f64>>, Vec<f64>) {
        let w: Vec<Point3<f64>> = (0..n)
            .map(|i| {
                let f = i as f64;
                Point3::new(f * 0.4, (f * 1.3).sin(), 0.2 * (f * 0.7).cos())
            })
            .collect();
        let t = (0..n - 1)
            .map(|i| 0.3 + 0.17 * ((i * 5) % 7) as f64)
            .collect();
        (w, t)
    }

    #[test]
    fn matches_brute_force_kkt() {
        for n in [2, 3, 5, 11, 17] {
            let (w, t) = zigzag(n);
            let fast = solve(&w, &t).unwrap();
            let reference = kkt_solve(&w, &t);
            let (cf, cr) = (fast.snap_cost(), reference.snap_cost());
            assert!((cf - cr).abs() <= 1e-7 * cr.max(1.0), "n={n}: {cf} vs {cr}");
            for k in 0..=200 {
                let tt = fast.duration() * k as f64 / 200.0;
                for d in 0..4 {
                    let (a, b) = (fast.eval(tt, d), reference.eval(tt, d));
                    assert!(
                        (a - b).norm() <= 1e-6 * (1.0 + b.norm()),
                        "n={n} t={tt} d={d}"
                    );
                }
            }
        }
    }

    #[test]
    fn interpolates_continuous_and_rests() {
        let (w, t) = zigzag(9);
        let traj = solve(&w, &t).unwrap();
        let knots = traj.knots().to_vec();
        for (i, wp) in w.iter().enumerate() {
            assert!((traj.eval(knots[i], 0) - wp.coords).norm() < 1e-9);
        }
        for j in 1..traj.pieces().len() {
            let (a, b) = (&traj.pieces()[j - 1], &traj.pieces()[j]);
            for d in 0..4 {
                let (l, r) = (a.eval(a.duration, d), b.eval(0.0, d));
                assert!(
                    (l - r).norm() < 1e-8 * (1.0 + l.norm()),
                    "knot {j} deriv {d}"
                );
            }
        }
        for d in 1..4 {
            assert!(traj.eval(0.0, d).norm() < 1e-9);
            assert!(traj.eval(traj.duration(), d).norm() < 1e-8);
        }
    }

    #[test]
    fn optimum_is_a_minimum_under_perturbation() {
        // Any admissible change of the free derivatives must not lower the cost.
        let (w, t) = zigzag(6);
        let best = solve(&w, &t).unwrap().snap_cost();
        let mut derivs = vec![SMatrix::<f64, 4, 3>::zeros(); w.len()];
        let traj = solve(&w, &t).unwrap();
        for (j, d) in derivs.iter_mut().enumerate() {
            let tt = traj.knots()[j];
            for r in 0..4 {
                d.set_row(r, &traj.eval(tt, r).transpose());
            }
        }
        for j in 1..w.len() - 1 {
            for r in 1..4 {
                let mut perturbed = derivs.clone();
                perturbed[j][(r, 1)] += 0.05;
                let pieces = (0..t.len())
                    .map(|i| piece_from_endpoints(t[i], &perturbed[i], &perturbed[i + 1]))
                    .collect();
                let cost = PiecewisePoly::new(pieces).snap_cost();
                assert!(cost > best, "knot {j} order {r}: {cost} <= {best}");
            }
        }
    }

    #[test]
    fn bad_inputs_are_refused() {
        let w = vec![Point3::origin(), Point3::new(1.0, 0.0, 0.0)];
        assert_eq!(solve(&w[..1], &[]), Err(MinSnapError::TooFewWaypoints(1)));
        assert!(matches!(
            solve(&w, &[1.0, 2.0]),
            Err(MinSnapError::TimeCount { .. })
        ));
        assert!(matches!(
            solve(&w, &[-1.0]),
            Err(MinSnapError::BadTime { index: 0, .. })
        ));
        let nan = vec![Point3::origin(), Point3::new(f64::NAN, 0.0, 0.0)];
        assert_eq!(solve(&nan, &[1.0]), Err(MinSnapError::BadWaypoint(1)));
    }

    #[test]
    fn proportional_times_sum_to_total() {
        let (w, _) = zigzag(7);
        let t = proportional_times(&w, 6.0);
        assert!((t.iter().sum::<f64>() - 6.0).abs() < 1e-12);
        let d01 = (w[1] - w[0]).norm();
        let d12 = (w[2] - w[1]).norm();
        assert!((t[0] / t[1] - d01 / d12).abs() < 1e-12);
    }
}
