//! Planning one kineme end to end: spec → exact minimum snap → feasibility and geofence gate →
//! (if needed) constrained re-solve → verdict, CSV and SVG. What `swarmsign plan` prints.

use std::fmt;
use std::io::Write;
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use crate::fence::{FenceVerdict, Geofence};
use crate::kineme::KinemeSpec;
use crate::plot::{Panel, Path3, Series, Svg, PALETTE};
use crate::traj::allocation::{solve_allocated, Allocation};
use crate::traj::feasibility::{self, FeasibilityReport, Limit, VehicleLimits};
use crate::traj::minsnap::MinSnapError;
use crate::traj::qp::{self, Constraints, QpOutcome};
use crate::traj::PiecewisePoly;

/// Extra margin given to the QP's halfspaces (m), so that the solver's tolerance on an active
/// constraint cannot turn into a tiny breach in the rigorous fence check afterwards.
const QP_EXTRA_MARGIN_M: f64 = 0.01;

/// Everything a plan needs.
pub struct PlanRequest {
    /// The kineme, in LOCAL_NED.
    pub spec: KinemeSpec,
    /// Vehicle limits.
    pub limits: VehicleLimits,
    /// The geofence (its own margin applies).
    pub fence: Geofence,
    /// Time allocation.
    pub allocation: Allocation,
}

/// What the constrained re-solve did.
#[derive(Debug, Clone)]
pub enum Rescue {
    /// Not needed: the unconstrained optimum passed the fence and speed checks.
    NotNeeded,
    /// The fence is not one convex region, so it has no halfspace form for the QP.
    NotExpressible,
    /// The QP found no trajectory (solver status or reason).
    Failed(String),
    /// The QP found a trajectory; whether it passes every check is in the report's verdicts.
    Solved {
        /// Snap cost of the unconstrained optimum.
        unconstrained_cost: f64,
        /// Snap cost of the constrained one.
        constrained_cost: f64,
        /// Solve time.
        time: Duration,
    },
}

/// The outcome of planning.
pub struct PlanReport {
    /// The spec planned.
    pub spec: KinemeSpec,
    /// The trajectory to fly (constrained if the rescue solved, else the unconstrained optimum).
    pub trajectory: PiecewisePoly,
    /// Time of the unconstrained min-snap solve (allocation included).
    pub solve_time: Duration,
    /// Dynamic feasibility of `trajectory`.
    pub feasibility: FeasibilityReport,
    /// Geofence containment of `trajectory`.
    pub fence: FenceVerdict,
    /// The fence margin used (m).
    pub fence_margin_m: f64,
    /// What the constrained re-solve did.
    pub rescue: Rescue,
    /// The smallest duration at which the path would be dynamically feasible, when it is not.
    pub feasible_duration_s: Option<f64>,
}

impl PlanReport {
    /// Whether the trajectory may be flown: feasible and proved inside the fence.
    pub fn accepted(&self) -> bool {
        self.feasibility.feasible() && self.fence.is_inside()
    }

    /// Why the trajectory is refused, one line per reason (empty when accepted).
    pub fn reasons(&self) -> Vec<String> {
        let mut out = self.feasibility.describe_violations();
        out.extend(self.fence.refusal(self.fence_margin_m));
        if let Some(t) = self.feasible_duration_s {
            out.push(format!(
                "the same kineme is dynamically feasible with a duration of {t:.2} s or more"
            ));
        }
        out
    }

    /// Writes t, position, velocity, acceleration, jerk, thrust and body rate at `rate_hz`.
    pub fn write_csv(&self, mut w: impl Write, rate_hz: f64) -> std::io::Result<()> {
        writeln!(
            w,
            "t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,ax_m_s2,ay_m_s2,az_m_s2,jx_m_s3,jy_m_s3,jz_m_s3,thrust_g,body_rate_deg_s"
        )?;
        for (t, s) in samples(&self.trajectory, rate_hz) {
            let (thrust, rate) = thrust_and_rate(&s);
            write!(w, "{t:.4}")?;
            for v in &s {
                write!(w, ",{:.6},{:.6},{:.6}", v.x, v.y, v.z)?;
            }
            writeln!(w, ",{thrust:.5},{rate:.4}")?;
        }
        Ok(())
    }

    /// Writes the kineme's waypoints and the times the trajectory passes them (`t_s,x_m,y_m,z_m`,
    /// LOCAL_NED), so that another planner can be given the same problem.
    pub fn write_waypoints_csv(&self, mut w: impl Write) -> std::io::Result<()> {
        writeln!(w, "t_s,x_m,y_m,z_m")?;
        let mut t = 0.0;
        let durations =
            std::iter::once(0.0).chain(self.trajectory.pieces().iter().map(|p| p.duration));
        for (p, d) in self.spec.waypoints().iter().zip(durations) {
            t += d;
            writeln!(w, "{t:.6},{:.6},{:.6},{:.6}", p.x, p.y, p.z)?;
        }
        Ok(())
    }

    /// An SVG with the 3-D path (NED) and time plots of speed, thrust and body rate against their
    /// limits.
    pub fn svg(&self, limits: &VehicleLimits) -> String {
        let data: Vec<(f64, [Vector3<f64>; 4])> = samples(&self.trajectory, 100.0).collect();
        let t: Vec<f64> = data.iter().map(|d| d.0).collect();
        let speed: Vec<f64> = data.iter().map(|d| d.1[1].norm()).collect();
        let (thrust, rate): (Vec<f64>, Vec<f64>) =
            data.iter().map(|d| thrust_and_rate(&d.1)).unzip();
        // The view draws +z up the page: show north, east, up.
        let nea = |p: &Vector3<f64>| nalgebra::Point3::new(p.x, p.y, -p.z);
        let points: Vec<_> = data.iter().map(|d| nea(&d.1[0])).collect();
        let waypoints: Vec<_> = self
            .spec
            .waypoints()
            .iter()
            .map(|w| nea(&w.coords))
            .collect();
        let mut svg = Svg::new(900.0, 640.0);
        let verdict = if self.accepted() {
            "accepted"
        } else {
            "REFUSED"
        };
        svg.view3d(
            (0.0, 0.0, 420.0, 640.0),
            &format!(
                "{} {:.2} m, {:.1} s: {verdict}",
                self.spec.shape, self.spec.size_m, self.spec.duration_s
            ),
            &[
                Path3 {
                    points: &points,
                    colours: vec![PALETTE[0]; points.len()],
                    width: 2.0,
                },
                Path3 {
                    points: &waypoints,
                    colours: vec![PALETTE[8]; waypoints.len()],
                    width: 0.7,
                },
            ],
            ["N", "E", "up"],
        );
        let panels = [
            ("speed (m/s)", &speed, limits.speed_max_m_s, None),
            (
                "thrust [g]",
                &thrust,
                limits.thrust_max_g,
                Some(limits.thrust_min_g),
            ),
            ("body rate (deg/s)", &rate, limits.body_rate_max_deg_s, None),
        ];
        for (i, (title, y, hi, lo)) in panels.into_iter().enumerate() {
            let mut lims = vec![(hi, format!("limit {hi}"))];
            if let Some(lo) = lo {
                lims.push((lo, format!("limit {lo}")));
            }
            svg.panel(
                (420.0, 10.0 + 210.0 * i as f64, 470.0, 200.0),
                &Panel {
                    title: title.to_string(),
                    series: vec![Series {
                        label: title.split(' ').next().unwrap_or(title),
                        x: &t,
                        y,
                        colour: PALETTE[i + 1],
                    }],
                    limits: lims,
                },
            );
        }
        svg.finish()
    }
}

fn samples(
    traj: &PiecewisePoly,
    rate_hz: f64,
) -> impl Iterator<Item = (f64, [Vector3<f64>; 4])> + '_ {
    let n = (traj.duration() * rate_hz).ceil() as usize;
    (0..=n).map(move |i| {
        let t = (i as f64 / rate_hz).min(traj.duration());
        (t, traj.state(t))
    })
}

/// Mass-normalised thrust [g] and body rate (deg/s) of a flat state in NED.
fn thrust_and_rate(s: &[Vector3<f64>; 4]) -> (f64, f64) {
    let f = s[2] - feasibility::gravity_ned();
    let z = f.normalize();
    let j_perp = s[3] - z * s[3].dot(&z);
    (
        f.norm() / feasibility::G,
        (j_perp.norm() / f.norm()).to_degrees(),
    )
}

/// Plans a kineme: solve, check, rescue with the constrained QP when the fence or the speed limit
/// is what fails, and suggest a feasible duration when the dynamics fail.
pub fn plan(req: &PlanRequest) -> Result<PlanReport, MinSnapError> {
    let gravity = feasibility::gravity_ned();
    let margin = req.fence.margin_m();
    let waypoints = req.spec.waypoints();
    let start = Instant::now();
    let unconstrained = solve_allocated(
        &waypoints,
        req.spec.duration_s,
        req.allocation,
        &req.limits,
        gravity,
    )?;
    let solve_time = start.elapsed();
    let mut trajectory = unconstrained.clone();
    let mut feas = feasibility::check(&trajectory, &req.limits, gravity);
    let mut fence = req.fence.check_trajectory(&trajectory, margin);

    let needs_rescue = !fence.is_inside() || !feas.get(Limit::Speed).ok;
    let rescue = if !needs_rescue {
        Rescue::NotNeeded
    } else if let Some(halfspaces) = req.fence.halfspaces(margin + QP_EXTRA_MARGIN_M) {
        let times: Vec<f64> = unconstrained.pieces().iter().map(|p| p.duration).collect();
        let constraints = Constraints {
            halfspaces,
            speed_max: Some(req.limits.speed_max_m_s),
            subdivisions: 0,
        };
        let t0 = Instant::now();
        match qp::solve_constrained(&waypoints, &times, &constraints) {
            Ok(QpOutcome::Solved {
                trajectory: constrained,
                snap_cost,
                ..
            }) => {
                let time = t0.elapsed();
                trajectory = constrained;
                feas = feasibility::check(&trajectory, &req.limits, gravity);
                fence = req.fence.check_trajectory(&trajectory, margin);
                Rescue::Solved {
                    unconstrained_cost: unconstrained.snap_cost(),
                    constrained_cost: snap_cost,
                    time,
                }
            }
            Ok(QpOutcome::Failed(why)) => Rescue::Failed(why),
            Err(e) => Rescue::Failed(e.to_string()),
        }
    } else {
        Rescue::NotExpressible
    };

    let feasible_duration_s = if feas.feasible() {
        None
    } else {
        feasibility::stretch_to_feasible(&trajectory, &req.limits, gravity, 64.0)
            .map(|s| s.factor * req.spec.duration_s)
    };
    Ok(PlanReport {
        spec: req.spec.clone(),
        trajectory,
        solve_time,
        feasibility: feas,
        fence,
        fence_margin_m: margin,
        rescue,
        feasible_duration_s,
    })
}

impl fmt::Display for PlanReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.spec;
        writeln!(
            f,
            "kineme   {} size {:.3} m, normal [{:.3}, {:.3}, {:.3}], angle {:.1} deg, {:.2} s, centre [{:.2}, {:.2}, {:.2}] m NED",
            s.shape,
            s.size_m,
            s.normal[0],
            s.normal[1],
            s.normal[2],
            s.angle_rad.to_degrees(),
            s.duration_s,
            s.centre_m[0],
            s.centre_m[1],
            s.centre_m[2]
        )?;
        writeln!(
            f,
            "solve    {} pieces, exact minimum snap in {:.1} us, snap cost {:.4e}",
            self.trajectory.pieces().len(),
            self.solve_time.as_secs_f64() * 1e6,
            self.trajectory.snap_cost()
        )?;
        match &self.rescue {
            Rescue::NotNeeded => {}
            Rescue::NotExpressible => writeln!(
                f,
                "rescue   not tried: the fence is not a single convex region"
            )?,
            Rescue::Failed(why) => {
                writeln!(f, "rescue   constrained QP found no trajectory ({why})")?
            }
            Rescue::Solved {
                unconstrained_cost,
                constrained_cost,
                time,
            } => writeln!(
                f,
                "rescue   constrained QP in {:.1} ms: snap cost {:.4e} (unconstrained {:.4e})",
                time.as_secs_f64() * 1e3,
                constrained_cost,
                unconstrained_cost
            )?,
        }
        writeln!(f)?;
        writeln!(
            f,
            "  {:<16} {:>10} {:>12} {:>10} {:>8}  ok",
            "check", "peak", "certified", "limit", "at (s)"
        )?;
        for c in &self.feasibility.checks {
            let (name, unit) = c.limit.label();
            writeln!(
                f,
                "  {:<16} {:>10.3} {:>12.3} {:>10.3} {:>8.2}  {}   {unit}",
                name,
                c.peak,
                c.certified,
                c.bound,
                c.at_s,
                if c.ok { "yes" } else { "NO" }
            )?;
        }
        match &self.fence {
            FenceVerdict::Inside {
                min_clearance_m,
                at_s,
                certified_min_m,
            } => writeln!(
                f,
                "  {:<16} {:>10.3} {:>12.3} {:>10.3} {:>8.2}  yes   m",
                "fence clearance", min_clearance_m, certified_min_m, self.fence_margin_m, at_s
            )?,
            _ => writeln!(
                f,
                "  {:<16} {:>10} {:>12} {:>10.3} {:>8}  NO    m",
                "fence clearance", "-", "-", self.fence_margin_m, "-"
            )?,
        }
        writeln!(f)?;
        if self.accepted() {
            writeln!(
                f,
                "verdict  ACCEPTED: feasible and inside the fence over the whole {:.2} s",
                self.trajectory.duration()
            )
        } else {
            writeln!(f, "verdict  REFUSED:")?;
            for r in self.reasons() {
                writeln!(f, "  - {r}")?;
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kineme::{KinemeSpec, Shape};
    use nalgebra::{Point3, Vector3};

    /// The waypoints written for another planner are the ones the trajectory passes, at the
    /// times it passes them.
    #[test]
    fn written_waypoints_are_passed_at_their_times() {
        let spec = KinemeSpec::new(
            Shape::Star,
            0.6,
            Vector3::new(0.0, 1.0, 0.0),
            0.0,
            8.0,
            Point3::new(0.0, 0.0, -1.25),
        )
        .unwrap();
        let report = plan(&PlanRequest {
            spec,
            limits: VehicleLimits::default_quad(),
            fence: crate::fence::lab(),
            allocation: crate::traj::allocation::Allocation::Proportional,
        })
        .unwrap();
        let mut out = Vec::new();
        report.write_waypoints_csv(&mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let rows: Vec<Vec<f64>> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert_eq!(text.lines().next(), Some("t_s,x_m,y_m,z_m"));
        assert_eq!(rows.len(), report.spec.waypoints().len());
        assert_eq!(rows[0][0], 0.0);
        assert!((rows.last().unwrap()[0] - 8.0).abs() < 1e-5, "{rows:?}");
        for r in &rows {
            let p = report.trajectory.eval(r[0], 0);
            let d = (p - Vector3::new(r[1], r[2], r[3])).norm();
            assert!(d < 1e-5, "at t = {}: {d} m from the trajectory", r[0]);
        }
    }
}
