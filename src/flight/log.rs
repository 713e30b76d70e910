//! Flight log: planned vs actual at every setpoint sent, as CSV and SVG (the `.tlog` of every
//! frame is written by the link itself).

use std::io::Write;

use nalgebra::Point3;
use tokio::time::Instant;

use crate::mav::telemetry::VehicleState;
use crate::mav::vehicle::Setpoint;
use crate::plot::{Panel, Path3, Series, Svg, PALETTE};

/// One row: the setpoint sent and the latest position known when it was sent.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    /// Seconds since the first row.
    pub t_s: f64,
    /// Setpoint position (NED, m).
    pub setpoint: Point3<f64>,
    /// Vehicle position (NED, m), if known.
    pub position: Option<Point3<f64>>,
    /// Whether offboard control was ours (tracking is judged only then).
    pub in_control: bool,
}

impl LogRow {
    /// Setpoint-to-vehicle distance (m).
    pub fn error_m(&self) -> Option<f64> {
        self.position.map(|p| (p - self.setpoint).norm())
    }

    /// One line of [`CSV_HEADER`]'s columns.
    fn write_csv_line(&self, mut w: impl Write) -> std::io::Result<()> {
        let p = self.position.map_or([f64::NAN; 3], |p| [p.x, p.y, p.z]);
        writeln!(
            w,
            "{:.3},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
            self.t_s,
            self.setpoint.x,
            self.setpoint.y,
            self.setpoint.z,
            p[0],
            p[1],
            p[2],
            self.error_m().unwrap_or(f64::NAN)
        )
    }
}

/// The flight log's CSV columns (NED, m).
pub const CSV_HEADER: &str = "t_s,sp_x_m,sp_y_m,sp_z_m,x_m,y_m,z_m,error_m";

/// The flight log as a CSV file written while the vehicle flies, each row flushed as it is
/// recorded: a companion that is killed (or loses power) mid-flight leaves what it flew.
#[derive(Debug)]
pub struct LiveCsv {
    file: std::io::BufWriter<std::fs::File>,
}

impl LiveCsv {
    /// Creates (truncates) `path` and writes the header.
    pub fn create(path: &std::path::Path) -> std::io::Result<Self> {
        let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(file, "{CSV_HEADER}")?;
        file.flush()?;
        Ok(Self { file })
    }

    /// Appends one row and flushes it to the OS (20 small writes a second).
    pub fn push(&mut self, row: &LogRow) -> std::io::Result<()> {
        row.write_csv_line(&mut self.file)?;
        self.file.flush()
    }
}

/// Rows in time order.
#[derive(Debug, Clone, Default)]
pub struct FlightLog {
    /// The rows.
    pub rows: Vec<LogRow>,
    start: Option<Instant>,
}

impl FlightLog {
    /// Records a sent setpoint and returns the row.
    pub fn record(&mut self, sp: &Setpoint, state: &VehicleState, in_control: bool) -> &LogRow {
        let now = Instant::now();
        let start = *self.start.get_or_insert(now);
        self.rows.push(LogRow {
            t_s: (now - start).as_secs_f64(),
            setpoint: sp.position_m,
            position: state.position.as_ref().map(|p| p.value.position_m),
            in_control,
        });
        self.rows.last().expect("just pushed")
    }

    /// Largest tracking error while offboard control was ours (m).
    pub fn max_error_m(&self) -> f64 {
        self.rows
            .iter()
            .filter(|r| r.in_control)
            .filter_map(LogRow::error_m)
            .fold(0.0, f64::max)
    }

    /// Root-mean-square tracking error while offboard control was ours (m); 0 without rows.
    pub fn rms_error_m(&self) -> f64 {
        let e: Vec<f64> = self
            .rows
            .iter()
            .filter(|r| r.in_control)
            .filter_map(LogRow::error_m)
            .collect();
        if e.is_empty() {
            return 0.0;
        }
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    }

    /// An SVG: the planned and flown paths (north, east, up) and the tracking error over time,
    /// while offboard control was ours.
    pub fn svg(&self, title: &str) -> String {
        let up = |p: &Point3<f64>| Point3::new(p.x, p.y, -p.z);
        let ours: Vec<&LogRow> = self.rows.iter().filter(|r| r.in_control).collect();
        let planned: Vec<Point3<f64>> = ours.iter().map(|r| up(&r.setpoint)).collect();
        let flown: Vec<Point3<f64>> = ours
            .iter()
            .filter_map(|r| r.position.as_ref().map(up))
            .collect();
        let t: Vec<f64> = ours
            .iter()
            .filter(|r| r.position.is_some())
            .map(|r| r.t_s)
            .collect();
        let e: Vec<f64> = ours.iter().filter_map(|r| r.error_m()).collect();
        let mut svg = Svg::new(900.0, 500.0);
        svg.view3d(
            (0.0, 0.0, 450.0, 500.0),
            title,
            &[
                Path3 {
                    points: &planned,
                    colours: vec![PALETTE[8]; planned.len()],
                    width: 1.0,
                },
                Path3 {
                    points: &flown,
                    colours: vec![PALETTE[0]; flown.len()],
                    width: 1.5,
                },
            ],
            ["N", "E", "up"],
        );
        svg.panel(
            (450.0, 20.0, 440.0, 260.0),
            &Panel {
                title: "tracking error (m); grey = planned, blue = flown".into(),
                series: vec![Series {
                    label: "error",
                    x: &t,
                    y: &e,
                    colour: PALETTE[1],
                }],
                limits: vec![],
            },
        );
        svg.finish()
    }
}
