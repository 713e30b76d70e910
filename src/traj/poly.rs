//! Piecewise polynomials in 3-D: the trajectory representation shared by planning, feasibility,
//! the geofence check, the dataset generator and the setpoint streamer.
//!
//! Each piece is a degree-8 polynomial per axis in the local time `τ ∈ [0, T_i]`, stored in the power
//! basis. Rigorous bounds over an interval come from the Bernstein form (convex-hull property).

use nalgebra::Vector3;

/// Polynomial degree of every piece (the paper's degree).
pub const DEGREE: usize = 8;
/// Coefficients per axis and piece.
pub const NCOEF: usize = DEGREE + 1;

/// One polynomial piece: `p(τ) = Σ_k coeffs[axis][k] τ^k` for `τ ∈ [0, duration]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Piece {
    /// Duration of the piece (s), > 0.
    pub duration: f64,
    /// Power-basis coefficients, per axis (x, y, z).
    pub coeffs: [[f64; NCOEF]; 3],
}

impl Piece {
    /// Value of the `deriv`-th derivative at local time `tau`.
    pub fn eval(&self, tau: f64, deriv: usize) -> Vector3<f64> {
        Vector3::from_fn(|axis, _| eval_1d(&self.coeffs[axis], tau, deriv))
    }

    /// Bernstein control points of the `deriv`-th derivative on the local interval `[t0, t1]`,
    /// per axis. The derivative's values over `[t0, t1]` lie in the convex hull of these points.
    pub fn bernstein(&self, deriv: usize, t0: f64, t1: f64) -> Vec<Vector3<f64>> {
        let per_axis: Vec<Vec<f64>> = (0..3)
            .map(|axis| bernstein_1d(&derivative_coeffs(&self.coeffs[axis], deriv), t0, t1))
            .collect();
        (0..per_axis[0].len())
            .map(|i| Vector3::new(per_axis[0][i], per_axis[1][i], per_axis[2][i]))
            .collect()
    }
}

/// Power-basis coefficients of the `deriv`-th derivative (degree drops by `deriv`).
pub fn derivative_coeffs(c: &[f64], deriv: usize) -> Vec<f64> {
    if deriv >= c.len() {
        return vec![0.0];
    }
    (deriv..c.len())
        .map(|k| c[k] * falling_factorial(k, deriv))
        .collect()
}

/// `k (k-1) ... (k-r+1)`: the factor that the r-th derivative puts on `τ^k`.
pub fn falling_factorial(k: usize, r: usize) -> f64 {
    (0..r).map(|i| (k - i) as f64).product()
}

fn eval_1d(c: &[f64; NCOEF], tau: f64, deriv: usize) -> f64 {
    // Horner on the derivative's coefficients, without allocating.
    let mut acc = 0.0;
    for k in (deriv..NCOEF).rev() {
        acc = acc * tau + c[k] * falling_factorial(k, deriv);
    }
    acc
}

/// The linear map from power coefficients (degree `n`) to Bernstein coefficients on `[t0, t1]`:
/// `m[j][k]` is the weight of coefficient k in control point j.
pub fn power_to_bernstein(n: usize, t0: f64, t1: f64) -> Vec<Vec<f64>> {
    let columns: Vec<Vec<f64>> = (0..=n)
        .map(|k| {
            let mut unit = vec![0.0; n + 1];
            unit[k] = 1.0;
            bernstein_1d(&unit, t0, t1)
        })
        .collect();
    (0..=n)
        .map(|j| (0..=n).map(|k| columns[k][j]).collect())
        .collect()
}

/// Bernstein coefficients of the polynomial `Σ a_k τ^k` (any degree) restricted to `τ ∈ [t0, t1]`.
pub fn bernstein_1d(a: &[f64], t0: f64, t1: f64) -> Vec<f64> {
    let n = a.len() - 1;
    let h = t1 - t0;
    // Re-expand around t0 and scale to s ∈ [0, 1]: q(s) = p(t0 + h s) = Σ b_k s^k.
    let mut shifted = a.to_vec();
    for i in 0..n {
        for k in (i..n).rev() {
            shifted[k] += t0 * shifted[k + 1];
        }
    }
    let mut hk = 1.0;
    for b in shifted.iter_mut() {
        *b *= hk;
        hk *= h;
    }
    // Power to Bernstein: β_i = Σ_{k ≤ i} C(i,k) / C(n,k) b_k.
    (0..=n)
        .map(|i| {
            (0..=i)
                .map(|k| binomial(i, k) / binomial(n, k) * shifted[k])
                .sum()
        })
        .collect()
}

/// Coefficients of the product of two polynomials in the power basis.
pub fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

fn binomial(n: usize, k: usize) -> f64 {
    (0..k).fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
}

/// A trajectory: pieces back to back from `t = 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewisePoly {
    pieces: Vec<Piece>,
    /// Start time of each piece, plus the total duration at the end.
    knots: Vec<f64>,
}

impl PiecewisePoly {
    /// Builds a trajectory from pieces (at least one, each of positive duration).
    pub fn new(pieces: Vec<Piece>) -> Self {
        assert!(!pieces.is_empty(), "a trajectory needs at least one piece");
        let mut knots = Vec::with_capacity(pieces.len() + 1);
        let mut t = 0.0;
        knots.push(t);
        for p in &pieces {
            assert!(p.duration > 0.0, "piece durations must be positive");
            t += p.duration;
            knots.push(t);
        }
        Self { pieces, knots }
    }

    /// The pieces, in time order.
    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// Start time of every piece plus the end time.
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        *self.knots.last().expect("non-empty")
    }

    /// Index of the piece that holds `t` and the local time in it; `t` is clamped to the duration.
    pub fn locate(&self, t: f64) -> (usize, f64) {
        let t = t.clamp(0.0, self.duration());
        let i = self.knots[1..self.pieces.len()].partition_point(|&k| k <= t);
        (i, t - self.knots[i])
    }

    /// The `deriv`-th derivative at time `t` (0 = position). Times outside the duration clamp to
    /// the ends, so a finished trajectory holds its end state.
    pub fn eval(&self, t: f64, deriv: usize) -> Vector3<f64> {
        let (i, tau) = self.locate(t);
        self.pieces[i].eval(tau, deriv)
    }

    /// Position, velocity, acceleration and jerk at `t`.
    pub fn state(&self, t: f64) -> [Vector3<f64>; 4] {
        let (i, tau) = self.locate(t);
        let p = &self.pieces[i];
        [
            p.eval(tau, 0),
            p.eval(tau, 1),
            p.eval(tau, 2),
            p.eval(tau, 3),
        ]
    }

    /// The same path flown `k` times slower: `p_k(t) = p(t / k)`, so velocity, acceleration and
    /// jerk scale by `1/k`, `1/k²`, `1/k³`.
    pub fn time_stretched(&self, k: f64) -> Self {
        assert!(k > 0.0, "stretch factor must be positive");
        let pieces = self
            .pieces
            .iter()
            .map(|p| {
                let mut coeffs = p.coeffs;
                for axis in coeffs.iter_mut() {
                    let mut s = 1.0;
                    for c in axis.iter_mut() {
                        *c *= s;
                        s /= k;
                    }
                }
                Piece {
                    duration: p.duration * k,
                    coeffs,
                }
            })
            .collect();
        Self::new(pieces)
    }

    /// The same trajectory moved by `offset` (positions only).
    pub fn translated(&self, offset: Vector3<f64>) -> Self {
        let pieces = self
            .pieces
            .iter()
            .map(|p| {
                let mut coeffs = p.coeffs;
                for axis in 0..3 {
                    coeffs[axis][0] += offset[axis];
                }
                Piece {
                    duration: p.duration,
                    coeffs,
                }
            })
            .collect();
        Self::new(pieces)
    }

    /// Integral of the squared snap over the whole duration, exact (closed form per piece).
    pub fn snap_cost(&self) -> f64 {
        self.pieces
            .iter()
            .map(|p| {
                (0..3)
                    .map(|axis| {
                        let s = derivative_coeffs(&p.coeffs[axis], 4);
                        let mut total = 0.0;
                        for (i, si) in s.iter().enumerate() {
                            for (j, sj) in s.iter().enumerate() {
                                let e = (i + j + 1) as i32;
                                total += si * sj * p.duration.powi(e) / e as f64;
                            }
                        }
                        total
                    })
                    .sum::<f64>()
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_piece() -> Piece {
        let mut coeffs = [[0.0; NCOEF]; 3];
        for (axis, row) in coeffs.iter_mut().enumerate() {
            for (k, c) in row.iter_mut().enumerate() {
                *c = ((axis * 7 + k * 3) % 5) as f64 - 2.0 + 0.1 * k as f64;
            }
        }
        Piece {
            duration: 1.3,
            coeffs,
        }
    }

    #[test]
    fn derivative_matches_finite_difference() {
        let p = sample_piece();
        let h = 1e-6;
        for d in 0..4 {
            let fd = (p.eval(0.7 + h, d) - p.eval(0.7 - h, d)) / (2.0 * h);
            let exact = p.eval(0.7, d + 1);
            assert!(
                (fd - exact).norm() < 1e-4 * (1.0 + exact.norm()),
                "deriv {d}"
            );
        }
    }

    #[test]
    fn bernstein_hull_bounds_samples_and_hits_ends() {
        let p = sample_piece();
        for d in 0..4 {
            let cp = p.bernstein(d, 0.2, 1.1);
            assert!((cp[0] - p.eval(0.2, d)).norm() < 1e-9);
            assert!((cp[cp.len() - 1] - p.eval(1.1, d)).norm() < 1e-9);
            for axis in 0..3 {
                let lo = cp.iter().map(|v| v[axis]).fold(f64::INFINITY, f64::min);
                let hi = cp.iter().map(|v| v[axis]).fold(f64::NEG_INFINITY, f64::max);
                for i in 0..=100 {
                    let v = p.eval(0.2 + 0.9 * i as f64 / 100.0, d)[axis];
                    assert!(v >= lo - 1e-9 && v <= hi + 1e-9);
                }
            }
        }
    }

    #[test]
    fn stretch_scales_derivatives() {
        let traj = PiecewisePoly::new(vec![sample_piece(), sample_piece()]);
        let k = 2.5;
        let s = traj.time_stretched(k);
        assert!((s.duration() - k * traj.duration()).abs() < 1e-12);
        for d in 0..4 {
            let a = s.eval(1.0 * k, d);
            let b = traj.eval(1.0, d) / k.powi(d as i32);
            assert!((a - b).norm() < 1e-9 * (1.0 + b.norm()));
        }
    }

    #[test]
    fn locate_and_clamp() {
        let traj = PiecewisePoly::new(vec![sample_piece(), sample_piece()]);
        assert_eq!(traj.locate(0.0).0, 0);
        assert_eq!(traj.locate(1.3).0, 1);
        assert_eq!(traj.locate(100.0), (1, 1.3));
        assert_eq!(traj.eval(-1.0, 0), traj.eval(0.0, 0));
    }

    #[test]
    fn snap_cost_matches_quadrature() {
        let traj = PiecewisePoly::new(vec![sample_piece()]);
        let n = 20000;
        let h = traj.duration() / n as f64;
        let quad: f64 = (0..n)
            .map(|i| traj.eval((i as f64 + 0.5) * h, 4).norm_squared() * h)
            .sum();
        assert!((quad - traj.snap_cost()).abs() < 1e-5 * quad);
    }
}
