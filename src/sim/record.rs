//! The simulated vehicle's true path, sampled for a dry run's log (`sim_truth.csv`), so that a
//! dry run's tracking can be measured against the truth the way a SITL run's is against the
//! firmware's ground truth (tools/sitl/).

use std::io::Write;
use std::time::Duration;

use nalgebra::Point3;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use super::SimTruth;
use crate::mav::tlog;

/// How often the truth is sampled (50 Hz).
pub const PERIOD: Duration = Duration::from_millis(20);

/// One sample: the tlog clock (µs since the Unix epoch, as the flight's `.tlog` stamps its
/// frames) and the true position, LOCAL_NED (m).
pub type Sample = (u64, Point3<f64>);

/// Samples the truth until [`TruthRecorder::finish`].
pub struct TruthRecorder {
    stop: watch::Sender<bool>,
    task: JoinHandle<Vec<Sample>>,
}

impl TruthRecorder {
    /// Starts sampling `truth` every [`PERIOD`] on the runtime's clock.
    pub fn start(truth: watch::Receiver<SimTruth>) -> Self {
        let (stop, mut stopped) = watch::channel(false);
        let task = tokio::spawn(async move {
            let mut samples = Vec::new();
            let mut tick = tokio::time::interval(PERIOD);
            loop {
                tokio::select! {
                    _ = tick.tick() => {
                        samples.push((tlog::now_us(), truth.borrow().position_m));
                    }
                    _ = stopped.changed() => return samples,
                }
            }
        });
        Self { stop, task }
    }

    /// Stops sampling; the samples so far.
    pub async fn finish(self) -> Vec<Sample> {
        let _ = self.stop.send(true);
        self.task.await.unwrap_or_default()
    }
}

/// Writes samples as CSV: `t_us,x_m,y_m,z_m`.
pub fn write_csv(samples: &[Sample], mut w: impl Write) -> std::io::Result<()> {
    writeln!(w, "t_us,x_m,y_m,z_m")?;
    for (t, p) in samples {
        writeln!(w, "{t},{:.4},{:.4},{:.4}", p.x, p.y, p.z)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn samples_at_50_hz_and_writes_them() {
        let sim = crate::sim::spawn(crate::sim::SimConfig::new(crate::mav::Flavour::Px4))
            .await
            .unwrap();
        let rec = TruthRecorder::start(sim.truth());
        tokio::time::sleep(Duration::from_secs(1)).await;
        let samples = rec.finish().await;
        assert!(
            (50..=52).contains(&samples.len()),
            "{} samples in 1 s",
            samples.len()
        );
        assert_eq!(samples[10].0 - samples[9].0, 20_000);
        // On the ground at the sim's ground height.
        assert!((samples[0].1.z - 0.2).abs() < 1e-9, "{:?}", samples[0]);
        let mut out = Vec::new();
        write_csv(&samples[..2], &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert!(text.starts_with("t_us,x_m,y_m,z_m\n"), "{text}");
        assert_eq!(text.lines().count(), 3);
    }
}
