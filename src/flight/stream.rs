//! The 20 Hz setpoint streamer, a task of its own: each tick it samples the current target (a
//! hold point or a trajectory) at the tick's time on a monotonic clock, runs the monitors, and
//! sends SET_POSITION_TARGET_LOCAL_NED. A late tick pushes the next one a whole period on
//! (tokio's `MissedTickBehavior::Delay`), so sends are never bunched; `Skip` would not do: it
//! re-aligns to the original grid, and a tick 40 ms late is then followed by one 10 ms later. The
//! sample time comes from the clock, not from a tick count, so a late tick never shifts the
//! trajectory in time.
//!
//! The flight runner talks to it through watch channels: it sets the target and whether offboard
//! control is confirmed ours; the streamer reports progress and the first abort. Setpoints keep
//! flowing while the runner waits on mode changes, as PX4 requires.
//!
//! On an abort the streamer either stops at once (hands off: a pilot took over, or the link is
//! gone) or keeps the vehicle hovering at the last setpoint until the runner's abort action takes
//! the vehicle out of offboard, so it is never left in offboard without setpoints.

use std::sync::Arc;
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, Interval, MissedTickBehavior};

use super::log::{FlightLog, LiveCsv};
use super::monitor::{self, Abort, MonitorConfig};
use crate::fence::Geofence;
use crate::mav::telemetry::VehicleState;
use crate::mav::vehicle::{Setpoint, Vehicle};
use crate::traj::PiecewisePoly;

/// Setpoint period: 20 Hz, as MAVSDK's offboard plugin (PX4 needs more than 2 Hz).
pub const PERIOD: Duration = Duration::from_millis(50);

/// What the streamer should fly.
#[derive(Debug, Clone)]
pub enum Target {
    /// Hold a point.
    Hold(Point3<f64>),
    /// Follow a trajectory from the first tick after it was set; `id` tells segments apart.
    Follow {
        /// Segment id, reported back in [`StreamStatus::done`] when the trajectory has ended.
        id: u64,
        /// The trajectory (LOCAL_NED).
        trajectory: Arc<PiecewisePoly>,
    },
    /// Stop streaming and end the task.
    Stop,
}

/// What the streamer reports.
#[derive(Debug, Clone, Default)]
pub struct StreamStatus {
    /// The last segment whose trajectory was streamed to its end.
    pub done: Option<u64>,
    /// The first abort, if any.
    pub abort: Option<Abort>,
    /// Whether the task has ended (no more setpoints).
    pub stopped: bool,
}

/// Timing statistics of the setpoints actually sent.
#[derive(Debug, Clone, Default)]
pub struct TickStats {
    /// Setpoints sent.
    pub sent: u64,
    /// Periods without a send because the loop was a whole period late or more.
    pub missed: u64,
    /// Sends issued closer than half a period to the previous one (must stay 0).
    pub bunched: u64,
    /// Deviation of each send interval from its nearest whole number of periods (s), timed at
    /// the tick that sampled and issued the send (the send's own await is the link's time).
    pub jitter_s: Vec<f64>,
    last: Option<Instant>,
}

impl TickStats {
    fn record(&mut self, now: Instant) {
        if let Some(last) = self.last {
            let dt = (now - last).as_secs_f64();
            let period = PERIOD.as_secs_f64();
            if dt < period / 2.0 {
                self.bunched += 1;
            }
            let periods = (dt / period).round().max(1.0);
            self.missed += periods as u64 - 1;
            self.jitter_s.push((dt - periods * period).abs());
        }
        self.last = Some(now);
        self.sent += 1;
    }

    /// The q-quantile of the jitter (s); 0 when nothing was measured.
    pub fn jitter_quantile(&self, q: f64) -> f64 {
        if self.jitter_s.is_empty() {
            return 0.0;
        }
        let mut j = self.jitter_s.clone();
        j.sort_by(f64::total_cmp);
        j[((j.len() - 1) as f64 * q).round() as usize]
    }
}

/// The runner's side of a running streamer.
pub struct StreamerHandle {
    /// Set the target.
    pub target: watch::Sender<Target>,
    /// Set whether offboard control is confirmed ours.
    pub in_control: watch::Sender<bool>,
    /// Progress and aborts.
    pub status: watch::Receiver<StreamStatus>,
    /// The task; yields its timing statistics and log when it ends.
    pub join: JoinHandle<(TickStats, FlightLog)>,
}

/// Everything the streamer task owns.
pub struct StreamerConfig {
    /// The vehicle.
    pub vehicle: Arc<Vehicle>,
    /// The fence no setpoint may leave.
    pub fence: Geofence,
    /// Monitor thresholds.
    pub monitor: MonitorConfig,
    /// Raised by Ctrl-C.
    pub interrupt: watch::Receiver<bool>,
    /// Yaw to hold (rad, NED).
    pub yaw_rad: f64,
    /// The mocap / vision bridge the estimate depends on.
    pub mocap: Option<super::MocapWatch>,
    /// Where each logged row is also written as it happens.
    pub live_csv: Option<LiveCsv>,
}

/// Starts streaming a hold at `hold` (with offboard not yet ours).
pub fn spawn(cfg: StreamerConfig, hold: Point3<f64>) -> StreamerHandle {
    let (target_tx, target_rx) = watch::channel(Target::Hold(hold));
    let (control_tx, control_rx) = watch::channel(false);
    let (status_tx, status_rx) = watch::channel(StreamStatus::default());
    let join = tokio::spawn(run(cfg, target_rx, control_rx, status_tx));
    StreamerHandle {
        target: target_tx,
        in_control: control_tx,
        status: status_rx,
        join,
    }
}

async fn run(
    mut cfg: StreamerConfig,
    target: watch::Receiver<Target>,
    in_control: watch::Receiver<bool>,
    status: watch::Sender<StreamStatus>,
) -> (TickStats, FlightLog) {
    let mut stats = TickStats::default();
    let mut log = FlightLog::default();
    let mut live = cfg.live_csv.take();
    let mut record = |sp: &Setpoint, state: &VehicleState, ours: bool| {
        let row = log.record(sp, state, ours);
        if let Some(Err(e)) = live.as_mut().map(|l| l.push(row)) {
            // A full disk must not end a flight; the summary's figures come from memory.
            tracing::warn!("flight log: {e}; the CSV stops here");
            live = None;
        }
    };
    let mut ticker = setpoint_ticker();
    let mut segment: Option<(u64, Instant)> = None;
    let mut last_sp: Option<Setpoint> = None;
    // After a (not hands-off) abort: hover here until the vehicle leaves offboard or we are told
    // to stop.
    let mut hovering_at: Option<Point3<f64>> = None;
    loop {
        ticker.tick().await;
        let now = Instant::now();
        let state = cfg.vehicle.state().borrow().clone();
        let current = target.borrow().clone();
        if matches!(current, Target::Stop) {
            break;
        }
        if let Some(p) = hovering_at {
            if state.link_lost || (*in_control.borrow() && !state.is_companion_control()) {
                break; // The abort action took effect (or nobody is listening): done.
            }
            let sp = still(p, cfg.yaw_rad);
            if cfg.vehicle.send_setpoint(&sp).await.is_ok() {
                stats.record(now);
                record(&sp, &state, *in_control.borrow());
            }
            continue;
        }
        let sp = match &current {
            Target::Hold(p) => still(*p, cfg.yaw_rad),
            Target::Follow { id, trajectory } => {
                let start = match segment {
                    Some((sid, start)) if sid == *id => start,
                    _ => {
                        segment = Some((*id, now));
                        now
                    }
                };
                let t = (now - start).as_secs_f64();
                if t >= trajectory.duration() {
                    status.send_modify(|s| s.done = Some(*id));
                }
                let [p, v, a, _] = trajectory.state(t);
                Setpoint {
                    position_m: Point3::from(p),
                    velocity_m_s: v,
                    acceleration_m_s2: a,
                    yaw_rad: cfg.yaw_rad,
                }
            }
            Target::Stop => unreachable!("handled above"),
        };
        let verdict = if *cfg.interrupt.borrow() {
            Err(Abort::Interrupted)
        } else if let Some(Err(lost)) = cfg.mocap.as_ref().map(|m| m.check(&state)) {
            Err(lost)
        } else {
            monitor::check(
                &state,
                &sp.position_m,
                &cfg.fence,
                &cfg.monitor,
                *in_control.borrow(),
                now,
            )
        };
        if let Err(abort) = verdict {
            // The sample that aborted is logged too (its setpoint never went out), so that the
            // log's largest error is the one the abort names.
            record(&sp, &state, *in_control.borrow());
            let hands_off = abort.hands_off();
            status.send_modify(|s| s.abort = Some(abort));
            if hands_off {
                break;
            }
            // Hover at the last setpoint that passed every check (it was inside the fence).
            hovering_at = Some(
                last_sp.map_or(state_position(&state).unwrap_or(sp.position_m), |s| {
                    s.position_m
                }),
            );
            continue;
        }
        if cfg.vehicle.send_setpoint(&sp).await.is_ok() {
            stats.record(now);
            last_sp = Some(sp);
            record(&sp, &state, *in_control.borrow());
        }
    }
    status.send_modify(|s| s.stopped = true);
    (stats, log)
}

/// The 20 Hz tick: a late one pushes the next a whole period on (see the module's comment).
fn setpoint_ticker() -> Interval {
    let mut ticker = tokio::time::interval(PERIOD);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
    ticker
}

fn still(p: Point3<f64>, yaw_rad: f64) -> Setpoint {
    Setpoint {
        position_m: p,
        velocity_m_s: Vector3::zeros(),
        acceleration_m_s2: Vector3::zeros(),
        yaw_rad,
    }
}

fn state_position(state: &VehicleState) -> Option<Point3<f64>> {
    state.position.as_ref().map(|p| p.value.position_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tick after a late one comes a whole period later, not on the original grid.
    #[tokio::test(start_paused = true)]
    async fn a_late_tick_is_never_followed_by_a_bunched_one() {
        let mut ticker = setpoint_ticker();
        let mut stats = TickStats::default();
        // How long the loop is busy after each tick: a slow iteration (past the next deadline
        // by 4 to 120 ms) and then a quick one, which is where a re-aligning ticker bunches.
        for busy_ms in [90, 0, 54, 0, 56, 0, 75, 0, 99, 0, 100, 0, 170, 0] {
            ticker.tick().await;
            stats.record(Instant::now());
            // The paused clock moves only when told (or when every task waits).
            tokio::time::advance(Duration::from_millis(busy_ms)).await;
        }
        assert_eq!(stats.sent, 14);
        assert_eq!(stats.bunched, 0, "{:?}", stats.jitter_s);
    }

    #[test]
    fn tick_stats_count_missed_periods_and_bunched_sends() {
        let mut stats = TickStats::default();
        let t0 = Instant::now();
        for ms in [0, 50, 150, 160, 210] {
            stats.record(t0 + Duration::from_millis(ms));
        }
        assert_eq!((stats.sent, stats.missed, stats.bunched), (5, 1, 1));
        assert!((stats.jitter_quantile(1.0) - 0.040).abs() < 1e-9);
    }
}
