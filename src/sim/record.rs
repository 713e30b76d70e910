//! The simulated vehicle's true path, sampled for a dry run's log (`sim_truth.csv`), so that a
//! dry run's tracking can be measured against the truth the way a SITL run's is against the
//! firmware's ground truth (tools/sitl/).

use std::io::Write;
use std::time::Duration;

use nalgebra::{Point3, Quaternion, UnitQuaternion};
use tokio::sync::watch;
use tokio::task::JoinHandle;

use super::SimTruth;
use crate::mav::tlog;

/// How often the truth is sampled (50 Hz).
pub const PERIOD: Duration = Duration::from_millis(20);

/// One sample: the tlog clock (µs since the Unix epoch, as the flight's `.tlog` stamps its
/// frames), the true position, LOCAL_NED (m), and the attitude (body FRD to NED).
pub type Sample = (u64, Point3<f64>, UnitQuaternion<f64>);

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
                        let t = truth.borrow();
                        samples.push((tlog::now_us(), t.position_m, t.attitude));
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

/// The CSV columns: time (µs, the tlog clock), position LOCAL_NED (m), attitude body FRD to NED.
pub const CSV_HEADER: &str = "t_us,x_m,y_m,z_m,qw,qx,qy,qz";

/// Writes samples as CSV ([`CSV_HEADER`]).
pub fn write_csv(samples: &[Sample], mut w: impl Write) -> std::io::Result<()> {
    writeln!(w, "{CSV_HEADER}")?;
    for (t, p, q) in samples {
        writeln!(
            w,
            "{t},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5}",
            p.x, p.y, p.z, q.w, q.i, q.j, q.k
        )?;
    }
    Ok(())
}

/// Reads what [`write_csv`] wrote (or a SITL's ground truth in the same columns), in time order.
pub fn read_csv(text: &str) -> Result<Vec<Sample>, String> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim() == CSV_HEADER => {}
        other => {
            return Err(format!(
                "line 1: expected the header `{CSV_HEADER}`, found `{}`",
                other.map_or("", |(_, h)| h)
            ))
        }
    }
    let mut out: Vec<Sample> = Vec::new();
    for (i, line) in lines.filter(|(_, l)| !l.trim().is_empty()) {
        let bad = |why: &str| format!("line {}: {why}: `{line}`", i + 1);
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if cells.len() != 8 {
            return Err(bad("expected 8 columns"));
        }
        let t: u64 = cells[0]
            .parse()
            .map_err(|_| bad("time is not whole microseconds"))?;
        let v: Vec<f64> = cells[1..]
            .iter()
            .map(|c| c.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| bad("not a finite number"))?;
        if out.last().is_some_and(|(prev, _, _)| t <= *prev) {
            return Err(bad("time does not increase"));
        }
        let q = Quaternion::new(v[3], v[4], v[5], v[6]);
        if q.norm() < 0.5 {
            return Err(bad("the attitude quaternion is not a rotation"));
        }
        out.push((
            t,
            Point3::new(v[0], v[1], v[2]),
            UnitQuaternion::from_quaternion(q),
        ));
    }
    Ok(out)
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
        assert!(text.starts_with("t_us,x_m,y_m,z_m,qw,qx,qy,qz\n"), "{text}");
        assert_eq!(text.lines().count(), 3);
        // read back as written, to the precision written
        let back = read_csv(&text).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1].0, samples[1].0);
        assert!((back[1].1 - samples[1].1).norm() < 1e-4);
        assert!(back[1].2.angle_to(&samples[1].2) < 1e-4);
    }

    #[test]
    fn a_bad_truth_file_is_named_by_line() {
        let head = format!("{CSV_HEADER}\n");
        let ok = "1000,0,0,0,1,0,0,0\n";
        for (body, why) in [
            ("1000,0,0,0,1,0,0\n", "line 2: expected 8 columns"),
            ("1000,0,x,0,1,0,0,0\n", "line 2: not a finite number"),
            ("1000,0,0,0,0,0,0,0\n", "line 2: the attitude quaternion"),
            (
                "1000,0,0,0,1,0,0,0\n900,0,0,0,1,0,0,0\n",
                "line 3: time does not increase",
            ),
        ] {
            let err = read_csv(&format!("{head}{body}")).unwrap_err();
            assert!(err.starts_with(why), "{err}");
        }
        assert!(read_csv("t,x,y,z\n")
            .unwrap_err()
            .contains("expected the header"));
        assert_eq!(read_csv(&format!("{head}{ok}")).unwrap().len(), 1);
    }
}
