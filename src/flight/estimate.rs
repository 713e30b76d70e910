//! Before arming: can the autopilot's position estimate meet the script's tracking threshold?
//!
//! The tracking monitor compares the setpoint with the *estimated* position, so an estimate that
//! wanders as much as the threshold aborts a kineme in its first seconds (PX4 on a GNSS-grade
//! EKF hovers with about 0.5 m of wander, shared/NOTES.md). A kineme flight therefore needs the
//! estimate's 1-sigma horizontal accuracy to be at most [`SIGMAS_INSIDE`] times smaller than
//! `tracking_error_max_m`: mocap or VIO fused by the autopilot, as the paper's flights had.

use std::fmt;
use std::time::Duration;

use crate::flight::script::{FlightScript, StepSpec};
use crate::mav::telemetry::{EstimateAccuracy, Stamped};
use crate::mav::vehicle::Vehicle;
use crate::mav::Flavour;

/// A 2-sigma excursion of the estimate must stay inside the tracking threshold.
pub const SIGMAS_INSIDE: f64 = 2.0;
/// At its worst in a flight the estimate's error reaches about this many times its reported
/// 1-sigma: PX4 v1.16 SITL on GNSS reported 0.204 m and aborted a kineme on 0.51 m (2.5 sigma).
pub const PEAK_SIGMAS: f64 = 2.5;
/// Where a flight's tracking error peaks, the vehicle's stray adds about this many times its
/// 1-sigma along the worst axis to the modelled response: the simulated ArduPilot flew a spiral
/// modelled 0.49 m off its setpoints 0.503 m off (its stray 0.02 m: 0.6 sigma), the simulated
/// PX4 0.513 m off a 1.0 m kineme whose modelled response the demo had held within 0.35 m (its
/// stray 0.085 m: 1.9 sigma or more), each the worst of its flight.
pub const STRAY_SIGMAS: f64 = 2.0;
/// GPS_RAW_INT's message id.
const GPS_RAW_INT_ID: u32 = 24;
/// How long to wait for the first accuracy report (PX4 sends ESTIMATOR_STATUS at 1 Hz).
pub const REPORT_WAIT: Duration = Duration::from_millis(2500);

/// The estimate judged against a script's tracking threshold.
#[derive(Debug, Clone, PartialEq)]
pub enum EstimateVerdict {
    /// The estimate is fine enough (or the script flies no kineme).
    Fits {
        /// What the autopilot reported.
        accuracy: EstimateAccuracy,
        /// The largest 1-sigma accuracy the threshold allows, m.
        needed_m: f64,
        /// The script's tracking threshold, m.
        threshold_m: f64,
    },
    /// Too coarse for the kinemes of this script.
    TooCoarse {
        /// What the autopilot reported.
        accuracy: EstimateAccuracy,
        /// The largest 1-sigma accuracy the threshold allows, m.
        needed_m: f64,
        /// The script's tracking threshold, m.
        threshold_m: f64,
    },
    /// The autopilot reports no accuracy in metres (ArduPilot): not checked.
    NotReported {
        /// The script's tracking threshold, m.
        threshold_m: f64,
    },
}

/// Judges an accuracy report against a script's threshold; `kinemes` says whether the script
/// flies any (a script of transits and hovers tolerates a coarse estimate).
pub fn judge(
    accuracy: Option<EstimateAccuracy>,
    threshold_m: f64,
    kinemes: bool,
) -> EstimateVerdict {
    let needed_m = threshold_m / SIGMAS_INSIDE;
    match accuracy {
        None => EstimateVerdict::NotReported { threshold_m },
        Some(accuracy) if kinemes && accuracy.worst_m() > needed_m => EstimateVerdict::TooCoarse {
            accuracy,
            needed_m,
            threshold_m,
        },
        Some(accuracy) => EstimateVerdict::Fits {
            accuracy,
            needed_m,
            threshold_m,
        },
    }
}

impl fmt::Display for EstimateVerdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let reported = |a: &EstimateAccuracy| {
            format!(
                "position estimate 1-sigma {:.3} m horizontal, {:.3} m vertical ({})",
                a.horizontal_m, a.vertical_m, a.source
            )
        };
        match self {
            EstimateVerdict::Fits {
                accuracy,
                needed_m,
                threshold_m,
            } => write!(
                f,
                "{}; tracking_error_max_m {threshold_m:.2} m needs <= {needed_m:.3} m: ok",
                reported(accuracy)
            ),
            EstimateVerdict::TooCoarse {
                accuracy,
                needed_m,
                threshold_m,
            } => write!(
                f,
                "{} is {:.3} m coarser than tracking_error_max_m {threshold_m:.2} m allows \
                 (<= {needed_m:.3} m): a kineme would abort on the estimate's wander; fuse \
                 mocap or VIO (README: \"Tracking threshold and the estimator\"), or raise the threshold knowingly",
                reported(accuracy),
                accuracy.worst_m() - needed_m
            ),
            EstimateVerdict::NotReported { threshold_m } => write!(
                f,
                "position estimate accuracy: not reported by the autopilot (ArduPilot off GPS \
                 gives no metres); tracking_error_max_m {threshold_m:.2} m assumes a mocap or \
                 VIO estimate"
            ),
        }
    }
}

/// The tracking error a planned flight should reach at its worst on this estimate: the
/// estimate's peak excursion and the largest error of the autopilot's modelled response to the
/// route's setpoints ([`super::sizing::response_error_m`]) plus the vehicle's stray there
/// ([`STRAY_SIGMAS`] of [`super::sizing::stray_sigma_m`]: it moves the vehicle where the
/// response peaks, so it adds to it), the estimate's and the vehicle's in quadrature: the two
/// are independent and seldom peak together. ArduCopter 4.5.7 SITL flew readback.toml on GNSS
/// (1-sigma 0.10 m, modelled response 0.28 m) 0.22 m off at worst: their root sum square says
/// 0.38 m, their sum 0.53 m.
#[derive(Debug, Clone, PartialEq)]
pub struct Forecast {
    /// The estimate's reported 1-sigma, m.
    pub sigma_m: f64,
    /// The response's largest distance from the setpoints, m.
    pub response_m: f64,
    /// The vehicle's stray where the response peaks ([`STRAY_SIGMAS`] sigma), m.
    pub stray_m: f64,
    /// Where that is (a segment, as `check` names it).
    pub worst: String,
    /// A duration that segment's response would fit the threshold in, when it does not (s).
    pub slower: Option<f64>,
    /// [`PEAK_SIGMAS`] sigma and the response's error with the stray in quadrature, m.
    pub peak_m: f64,
    /// The script's tracking threshold, m.
    pub threshold_m: f64,
}

impl Forecast {
    /// The forecast for a verdict that fits (`None` for the others: refused already, or no
    /// figure to forecast from); `stray_sigma_m` is the vehicle's stray along its worst axis.
    pub fn new(
        verdict: &EstimateVerdict,
        response_m: f64,
        stray_sigma_m: f64,
        worst: String,
    ) -> Option<Self> {
        let EstimateVerdict::Fits {
            accuracy,
            threshold_m,
            ..
        } = verdict
        else {
            return None;
        };
        let sigma_m = accuracy.worst_m();
        let stray_m = STRAY_SIGMAS * stray_sigma_m;
        Some(Self {
            sigma_m,
            response_m,
            stray_m,
            worst,
            slower: None,
            peak_m: (PEAK_SIGMAS * sigma_m).hypot(response_m + stray_m),
            threshold_m: *threshold_m,
        })
    }

    /// Whether the flight would abort on its own threshold.
    pub fn aborts(&self) -> bool {
        self.peak_m > self.threshold_m
    }

    /// The largest response error this estimate and the stray leave room for under the
    /// threshold, m.
    pub fn response_budget_m(&self) -> f64 {
        response_budget_m(self.threshold_m, self.sigma_m, self.stray_m)
    }
}

/// The largest modelled response error a forecast passes under `threshold_m`, on an estimate of
/// 1-sigma `sigma_m`, with `stray_m` of the vehicle's stray added to the response (m): the
/// forecast's peak solved for the response.
pub fn response_budget_m(threshold_m: f64, sigma_m: f64, stray_m: f64) -> f64 {
    let estimate_m = PEAK_SIGMAS * sigma_m;
    ((threshold_m.powi(2) - estimate_m.powi(2)).max(0.0).sqrt() - stray_m).max(0.0)
}

impl fmt::Display for Forecast {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "tracking error forecast {:.2} m ({PEAK_SIGMAS} x 1-sigma {:.3} m of the estimate, in \
             quadrature with {:.2} m off the setpoints in the autopilot's modelled response at its \
             worst in {}, plus {:.2} m for the vehicle's stray) against tracking_error_max_m {:.2} m",
            self.peak_m, self.sigma_m, self.response_m, self.worst, self.stray_m, self.threshold_m
        )?;
        if self.aborts() {
            write!(
                f,
                ": {:.2} m over, the flight would abort on its own threshold; fly it slower \
                 (a longer duration_s, `send --duration`",
                self.peak_m - self.threshold_m
            )?;
            if let Some(d) = self.slower {
                write!(f, ": {d:.1} s would do")?;
            }
            write!(
                f,
                "), smaller, on a finer estimate, or raise the threshold knowingly"
            )
        } else {
            write!(f, ": ok")
        }
    }
}

/// Whether ArduPilot's EKF takes its horizontal position from GPS (EK3_SRC1_POSXY 3, the
/// default); an unreadable parameter counts as not.
async fn ardupilot_on_gps(vehicle: &Vehicle) -> bool {
    vehicle
        .params()
        .read("EK3_SRC1_POSXY")
        .await
        .is_ok_and(|p| p.value == 3.0)
}

/// Judges the autopilot's accuracy report (PX4 ESTIMATOR_STATUS or ODOMETRY, ArduPilot on GPS
/// its receiver's GPS_RAW_INT), waiting up to [`REPORT_WAIT`] for it.
///
/// Only a report sent after the survey began counts: an older one may describe the estimate
/// before the mocap bridge's poses were fused (a GNSS-grade 0.5 m that would refuse the flight).
pub async fn survey(vehicle: &Vehicle, script: &FlightScript) -> EstimateVerdict {
    let since = tokio::time::Instant::now();
    let fresh = |r: &Option<Stamped<EstimateAccuracy>>| r.is_some_and(|r| r.at >= since);
    let report = match vehicle.autopilot().flavour() {
        Flavour::Px4 => vehicle
            .wait_for(REPORT_WAIT, |s| fresh(&s.estimate_accuracy))
            .await
            .and_then(|s| s.estimate_accuracy),
        // ArduPilot sends no accuracy of its EKF in metres. On GPS (EK3_SRC1_POSXY 3) the
        // receiver's GPS_RAW_INT.h_acc is the estimate's; on ExternalNav the mocap bridge's own
        // check (the estimate sits on the poses) stands for it.
        // Asked for: ArduPilot streams nothing to a port whose SRn_* rates are 0.
        Flavour::ArduPilot if ardupilot_on_gps(vehicle).await => {
            let _ = vehicle.request_message(GPS_RAW_INT_ID).await;
            vehicle
                .wait_for(REPORT_WAIT, |s| fresh(&s.gnss_accuracy))
                .await
                .and_then(|s| s.gnss_accuracy)
        }
        Flavour::ArduPilot => None,
    }
    .map(|a| a.value);
    let kinemes = script
        .steps
        .iter()
        .any(|s| matches!(s, StepSpec::Kineme { .. } | StepSpec::Message(_)));
    judge(report, script.flight.tracking_error_max_m, kinemes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn acc(h: f64) -> EstimateAccuracy {
        EstimateAccuracy {
            horizontal_m: h,
            vertical_m: h,
            source: "ESTIMATOR_STATUS",
        }
    }

    /// PX4 on GNSS reported 0.209 m horizontal, 0.311 m vertical, and the gate said ok on the
    /// horizontal figure alone; a kineme in a vertical plane needs both.
    #[test]
    fn the_coarser_of_horizontal_and_vertical_is_judged() {
        let a = EstimateAccuracy {
            horizontal_m: 0.209,
            vertical_m: 0.311,
            source: "ESTIMATOR_STATUS",
        };
        let v = judge(Some(a), 0.5, true);
        assert!(matches!(v, EstimateVerdict::TooCoarse { .. }), "{v}");
        assert!(v.to_string().contains("0.061 m coarser"), "{v}");
        let unknown_vertical = EstimateAccuracy {
            vertical_m: f64::NAN,
            ..a
        };
        assert!(matches!(
            judge(Some(unknown_vertical), 0.5, true),
            EstimateVerdict::Fits { .. }
        ));
    }

    /// The stray adds to the response (it moves the vehicle where the response peaks), the
    /// estimate in quadrature; the budget is that forecast solved for the response.
    #[test]
    fn the_forecast_adds_the_stray_to_the_response_and_its_budget_leaves_room_for_it() {
        let fits = judge(Some(acc(0.04)), 0.5, true);
        let no_stray = Forecast::new(&fits, 0.45, 0.0, "step 2's kineme".into()).unwrap();
        assert!(!no_stray.aborts(), "{no_stray}");
        let px4 = Forecast::new(&fits, 0.45, 0.085, "step 2's kineme".into()).unwrap();
        assert!((px4.stray_m - 0.17).abs() < 1e-12);
        assert!((px4.peak_m - 0.1f64.hypot(0.62)).abs() < 1e-12, "{px4}");
        assert!(px4.aborts());
        let text = px4.to_string();
        assert!(
            text.contains("plus 0.17 m for the vehicle's stray") && text.contains("0.13 m over"),
            "{text}"
        );
        let budget = px4.response_budget_m();
        let at_budget = Forecast::new(&fits, budget, 0.085, String::new()).unwrap();
        assert!((at_budget.peak_m - 0.5).abs() < 1e-9, "{at_budget}");
        assert_eq!(response_budget_m(0.5, 0.3, 0.2), 0.0, "no room at all");
        assert!(Forecast::new(&judge(None, 0.5, true), 0.1, 0.085, String::new()).is_none());
    }

    #[test]
    fn a_gnss_grade_estimate_cannot_fly_kinemes_on_a_half_metre_threshold() {
        let v = judge(Some(acc(0.5)), 0.5, true);
        assert!(matches!(v, EstimateVerdict::TooCoarse { .. }), "{v}");
        let text = v.to_string();
        assert!(text.contains("0.250 m coarser"), "{text}");
        assert!(text.contains("<= 0.250 m"), "{text}");
        // Mocap grade fits; so does GNSS for a script without kinemes.
        assert!(matches!(
            judge(Some(acc(0.01)), 0.5, true),
            EstimateVerdict::Fits { .. }
        ));
        assert!(matches!(
            judge(Some(acc(0.5)), 0.5, false),
            EstimateVerdict::Fits { .. }
        ));
        assert!(matches!(
            judge(None, 0.5, true),
            EstimateVerdict::NotReported { .. }
        ));
        // The limit itself is allowed.
        assert!(matches!(
            judge(Some(acc(0.25)), 0.5, true),
            EstimateVerdict::Fits { .. }
        ));
    }
}
