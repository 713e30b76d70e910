//! `swarmsign listen`: every pose source on loopback or from real files, bad input counted and
//! skipped, and the outputs (UDP JSON lines, STATUSTEXT + NAMED_VALUE_INT) received for real.

mod common;

use std::io::Write;
use std::time::Duration;

use swarmsign::decoder::{BackendChoice, DecodeConfig, Decoder, Message};
use swarmsign::kineme::codebook::{Codebook, Direction};
use swarmsign::mav::dialect::{MavFrame, ODOMETRY_DATA};
use swarmsign::mav::frame::encode_v2;
use swarmsign::mav::link::{Link, LinkAddress, LinkConfig, Subscription};
use swarmsign::mav::tlog::write_record;
use swarmsign::mav::MavMessage;
use swarmsign::receiver::input::BadInput;
use swarmsign::receiver::sources::{self, EstimatorId, Source};
use swarmsign::receiver::{listen, ListenConfig, ListenSummary, Report, Sinks};
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

const ESTIMATOR: EstimatorId = EstimatorId {
    system_id: 1,
    component_id: 197,
};

fn config() -> ListenConfig {
    ListenConfig {
        decode: DecodeConfig::default(),
        max_delay_s: 1.0,
        camera: None,
        ..ListenConfig::new(Codebook::embedded())
    }
}

fn tiny() -> Decoder {
    Decoder::load(&common::tiny_model(), BackendChoice::Tract).expect("tiny model")
}

/// A pose 3 m ahead, moving slowly, at time `t`.
fn line(t: f64) -> String {
    format!(
        "{{\"t\":{t},\"p\":[{:.4},0.1,3.0],\"q\":[1,0,0,0]}}",
        0.2 * (t * 0.5).sin()
    )
}

/// Runs a listener over a source until `stop` or the source's end.
async fn run(
    source: Source,
    feed: impl AsyncFnOnce(Option<std::net::SocketAddr>),
) -> ListenSummary {
    let (tx, rx) = mpsc::channel(4096);
    let running = sources::start(&source, tx, Instant::now())
        .await
        .expect("source starts");
    let (stop_tx, stop) = watch::channel(false);
    let cfg = config();
    let listener =
        tokio::spawn(async move { listen(tiny(), rx, &Sinks::default(), &cfg, stop).await });
    feed(running.local_addr).await;
    // A replay ends by itself, after its last event, however loaded the machine; a live source
    // is given time to drain what was sent, then stopped.
    if !matches!(source, Source::Replay { .. }) {
        tokio::time::sleep(Duration::from_millis(300)).await;
        let _ = stop_tx.send(true);
    }
    let s = listener.await.unwrap().expect("inference works");
    running.task.abort();
    s
}

/// A pose estimator sending JSON lines to the listener's UDP source.
struct Peer {
    sock: UdpSocket,
    to: std::net::SocketAddr,
}

impl Peer {
    /// One datagram, then a pause, as a 30 Hz estimator's would be spaced on the paused clock.
    async fn send(&self, text: &str) {
        self.sock.send_to(text.as_bytes(), self.to).await.unwrap();
        tokio::time::sleep(Duration::from_micros(300)).await;
    }
}

/// Runs a listener on a UDP source fed by `feed`.
async fn run_udp(feed: impl AsyncFnOnce(&Peer)) -> ListenSummary {
    let source = Source::Udp {
        bind: "127.0.0.1:0".into(),
    };
    run(source, async |addr| {
        let peer = Peer {
            sock: UdpSocket::bind("127.0.0.1:0").await.unwrap(),
            to: addr.expect("udp address"),
        };
        feed(&peer).await
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn udp_json_lines_bad_input_is_counted_and_skipped() {
    common::limited(async {
        let s = run_udp(async |peer| {
            let send = async |text: String| peer.send(&text).await;
            // 13.3 s of good poses (one full window and more), three in one datagram
            let t = |k: usize| k as f64 / 30.0;
            for k in (0..400).step_by(4) {
                send(format!(
                    "{}\n{}\n{}\n",
                    line(t(k)),
                    line(t(k + 1)),
                    line(t(k + 2))
                ))
                .await;
                send(line(t(k + 3))).await;
            }
            send("{\"t\": 20.0, \"p\": [1, 2]".into()).await; // malformed
            send("not json at all".into()).await; // malformed
            send("{\"t\":20.0,\"p\":[null,0,3],\"q\":[1,0,0,0]}".into()).await; // non-finite
            send("{\"t\":20.0,\"p\":[0,0,3],\"q\":[0,0,0,0]}".into()).await; // zero quaternion
            send(line(5.0)).await; // backwards
            send(line(t(399))).await; // the time of the last good one: backwards too
                                      // a pose taken now but delivered 1.5 s late
            tokio::time::sleep(Duration::from_millis(1500)).await;
            send(line(13.34)).await; // stale
            send(line(13.5 + 1.5 + 0.1)).await; // on time again
        })
        .await;
        assert_eq!(s.input.accepted, 401, "{}", s.input);
        assert_eq!(s.input.skipped(BadInput::Malformed), 2, "{}", s.input);
        assert_eq!(s.input.skipped(BadInput::NonFinite), 2, "{}", s.input);
        assert_eq!(s.input.skipped(BadInput::Backwards), 2, "{}", s.input);
        assert_eq!(s.input.skipped(BadInput::Stale), 1, "{}", s.input);
        // 13.3 s of data: windows at 12 s, 12.5 s and 13 s
        assert!((2..=4).contains(&s.windows), "{} windows", s.windows);
    })
    .await;
}

/// Two transmitters tracked by one estimator: JSON lines carry `"id"`; each neighbour has its own
/// stream (time order, windows) and the windows due together go through the model in one batch.
#[tokio::test(start_paused = true)]
async fn udp_neighbours_by_id_each_get_their_windows_batched_together() {
    common::limited(async {
        let s = run_udp(async |peer| {
            let with_id = |id: u32, t: f64| line(t).replacen('{', &format!("{{\"id\":{id},"), 1);
            // 13.3 s of both, each frame's two poses in one datagram
            for k in 0..400 {
                let t = k as f64 / 30.0;
                peer.send(&format!("{}\n{}\n", with_id(3, t), with_id(4, t + 0.001)))
                    .await;
            }
            // neighbour 4 going back in time is refused; neighbour 3's stream is not its
            for text in [with_id(4, 1.0), with_id(3, 13.3 + 0.01)] {
                peer.send(&text).await;
            }
        })
        .await;
        assert_eq!(s.input.accepted, 801, "{}", s.input);
        assert_eq!(s.input.skipped(BadInput::Backwards), 1, "{}", s.input);
        assert_eq!(s.neighbours, [3, 4]);
        // windows at 12 s, 12.5 s and 13 s for each; two at a time once both were seen (the
        // first, seen alone, is decoded at once: the batch waits only for who was there before)
        assert!((4..=8).contains(&s.windows), "{} windows", s.windows);
        assert!(
            s.batches * 2 <= s.windows + 2,
            "{} windows in {} batches",
            s.windows,
            s.batches
        );
    })
    .await;
}

fn odometry(t: f64, frame: MavFrame) -> MavMessage {
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: (t * 1e6) as u64,
        x: 3.0,
        y: 0.2 * (t as f32).sin(),
        z: -0.3,
        q: [1.0, 0.0, 0.0, 0.0],
        frame_id: frame,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        ..Default::default()
    })
}

#[tokio::test(start_paused = true)]
async fn mavlink_odometry_from_the_estimator_only() {
    common::limited(async {
        let source = Source::Mavlink {
            address: LinkAddress::UdpIn("127.0.0.1:0".into()),
            estimator: ESTIMATOR,
        };
        let s = run(source, async |addr| {
            let to = addr.expect("link address").to_string();
            let estimator = Link::open(LinkConfig::new(LinkAddress::UdpOut(to.clone())))
                .await
                .unwrap();
            estimator.set_identity(1, 197);
            let other = Link::open(LinkConfig::new(LinkAddress::UdpOut(to)))
                .await
                .unwrap();
            other.set_identity(1, 1); // the autopilot's own ODOMETRY is not the neighbour
            for k in 0..30 {
                let t = 100.0 + k as f64 / 30.0;
                estimator
                    .send(odometry(t, MavFrame::MAV_FRAME_BODY_FRD))
                    .await
                    .unwrap();
                other
                    .send(odometry(t, MavFrame::MAV_FRAME_BODY_FRD))
                    .await
                    .unwrap();
                if k % 10 == 0 {
                    estimator
                        .send(odometry(t + 0.01, MavFrame::MAV_FRAME_LOCAL_NED))
                        .await
                        .unwrap();
                }
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
        })
        .await;
        assert_eq!(s.input.accepted, 30, "{}", s.input);
        assert_eq!(s.input.skipped(BadInput::WrongFrame), 3, "{}", s.input);
        assert_eq!(s.input.skipped_total(), 3, "{}", s.input);
    })
    .await;
}

fn replay(path: &std::path::Path) -> ListenSummary {
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(run(
        Source::Replay {
            path: path.to_path_buf(),
            estimator: ESTIMATOR,
            realtime: false,
        },
        async |_| {},
    ))
}

#[test]
fn replay_files_csv_jsonl_and_tlog() {
    let dir = tempfile::tempdir().unwrap();
    // CSV: header, 400 poses, a bad line and a NaN in the middle
    let csv = dir.path().join("poses.csv");
    let mut f = std::fs::File::create(&csv).unwrap();
    writeln!(f, "t,x,y,z,qw,qx,qy,qz").unwrap();
    for k in 0..400 {
        if k == 200 {
            writeln!(f, "6.7,1,2").unwrap();
            writeln!(f, "6.7,nan,0,3,1,0,0,0").unwrap();
        }
        writeln!(f, "{},0.1,0.0,3.0,1,0,0,0", k as f64 / 30.0).unwrap();
    }
    drop(f);
    let s = replay(&csv);
    assert_eq!(s.input.accepted, 400, "{}", s.input);
    assert_eq!(s.input.skipped(BadInput::Malformed), 1);
    assert_eq!(s.input.skipped(BadInput::NonFinite), 1);
    assert!(s.windows >= 2, "{} windows", s.windows);

    // JSON lines with one broken line
    let jsonl = dir.path().join("poses.jsonl");
    let text: String = (0..50).map(|k| line(k as f64 / 30.0) + "\n").collect();
    std::fs::write(&jsonl, text + "{oops}\n").unwrap();
    let s = replay(&jsonl);
    assert_eq!(
        (s.input.accepted, s.input.skipped(BadInput::Malformed)),
        (50, 1)
    );

    // a tlog with the estimator's ODOMETRY, one in a wrong frame, and an autopilot's
    let tlog = dir.path().join("flight.tlog");
    let mut f = std::fs::File::create(&tlog).unwrap();
    let header = |sys: u32, comp: u8, seq: u8| mavlink::MavHeader {
        system_id: sys,
        component_id: comp,
        sequence: seq,
    };
    for k in 0..40u8 {
        let t = k as f64 / 30.0;
        let frame = encode_v2(
            header(1, 197, k),
            &odometry(t, MavFrame::MAV_FRAME_BODY_FRD),
            None,
        );
        write_record(&mut f, (t * 1e6) as u64, &frame).unwrap();
        let frame = encode_v2(
            header(1, 1, k),
            &odometry(t, MavFrame::MAV_FRAME_BODY_FRD),
            None,
        );
        write_record(&mut f, (t * 1e6) as u64, &frame).unwrap();
    }
    let bad = encode_v2(
        header(1, 197, 99),
        &odometry(2.0, MavFrame::MAV_FRAME_LOCAL_NED),
        None,
    );
    write_record(&mut f, 2_000_000, &bad).unwrap();
    drop(f);
    let s = replay(&tlog);
    assert_eq!(s.input.accepted, 40, "{}", s.input);
    assert_eq!(s.input.skipped(BadInput::WrongFrame), 1);
}

/// What one emitted report arrives as: its JSON line, its STATUSTEXT and its NAMED_VALUE_INT.
async fn outputs(
    json_rx: &UdpSocket,
    gcs_rx: &mut Subscription,
) -> (serde_json::Value, String, (String, i32)) {
    let mut buf = [0u8; 4096];
    let (n, _) = tokio::time::timeout(Duration::from_secs(2), json_rx.recv_from(&mut buf))
        .await
        .expect("a JSON line arrives")
        .unwrap();
    let line = serde_json::from_slice(&buf[..n]).unwrap();
    let (mut text, mut value) = (None, None);
    while text.is_none() || value.is_none() {
        let r = gcs_rx
            .recv(Duration::from_secs(2))
            .await
            .expect("MAVLink output arrives");
        match &r.frame.msg {
            MavMessage::STATUSTEXT(s) => text = Some(s.text.to_str().unwrap().to_string()),
            MavMessage::NAMED_VALUE_INT(v) => {
                value = Some((v.name.to_str().unwrap().to_string(), v.value))
            }
            _ => {}
        }
    }
    (line, text.unwrap(), value.unwrap())
}

#[tokio::test(start_paused = true)]
async fn messages_reach_udp_and_the_autopilot() {
    common::limited(async {
        let book = Codebook::embedded();
        let meaning = book.message("orbit", 2, Direction::Up).unwrap();
        let report = Report {
            neighbour: 0,
            message: Message {
                class_id: 2,
                class_name: "circle".into(),
                probability: 0.91,
                size_m: 0.74,
                normal: [0.0, -1.0, 0.0],
                model_normal: [0.0, -1.0, 0.0],
                model_size_m: 0.71,
                start_s: 3.0,
                end_s: 11.0,
                window_start_s: 0.5,
            },
            meaning: Some(meaning.clone()),
            decoded_at_s: 11.4,
        };
        // 2 (circle) * 100 + level 2 * 10 + up (2)
        assert_eq!(report.code(), 222);

        let json_rx = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let gcs = Link::open(LinkConfig::new(LinkAddress::UdpIn("127.0.0.1:0".into())))
            .await
            .unwrap();
        let mut gcs_rx = gcs.subscribe();
        let gcs_addr = gcs.local_addr().unwrap().to_string();
        let sinks = Sinks {
            udp: Some(Sinks::udp_to(json_rx.local_addr().unwrap()).await.unwrap()),
            mavlink: Some(
                Link::open(LinkConfig::new(LinkAddress::UdpOut(gcs_addr)))
                    .await
                    .unwrap(),
            ),
            started: Some(Instant::now()),
            ..Sinks::default()
        };
        sinks.emit(&report).await;
        let (v, text, value) = outputs(&json_rx, &mut gcs_rx).await;
        assert_eq!(v["class_name"], "circle");
        assert_eq!(v["meaning"]["word"], "orbit");
        assert_eq!(v["meaning"]["level"], 2);
        assert_eq!(v["decoded_at_s"], 11.4);
        assert_eq!(text, "kineme orbit L2 up (circle p=0.91)");
        assert_eq!(value, ("kineme".to_string(), 222));

        // another neighbour's message is named after it
        let from_tag_7 = Report {
            neighbour: 7,
            ..report.clone()
        };
        sinks.emit(&from_tag_7).await;
        let (v, text, value) = outputs(&json_rx, &mut gcs_rx).await;
        assert_eq!(v["neighbour"], 7);
        assert_eq!(text, "kineme 7: orbit L2 up (circle p=0.91)");
        assert_eq!(value, ("kineme7".to_string(), 222));
    })
    .await;
}

#[test]
fn replay_through_the_cli() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("poses.csv");
    let text: String = (0..420)
        .map(|k| format!("{},0.1,0.0,3.0,1,0,0,0\n", k as f64 / 30.0))
        .collect();
    std::fs::write(&csv, text + "oops\n").unwrap();
    let replay = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_swarmsign"))
            .args(["listen", "--tract"])
            .args(extra)
            .arg("--replay")
            .arg(&csv)
            .arg("--model")
            .arg(common::tiny_model())
            .output()
            .unwrap()
    };
    let out = replay(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("420 accepted, 1 malformed"), "{err}");
    // a hold out of its range is refused, saying the range
    let out = replay(&["--hold", "12"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("--hold must be 0 to 10 s, got 12"), "{err}");
    // no source: a usage error naming the choices
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_swarmsign"))
        .args(["listen"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("--mavlink") && err.contains("--replay"),
        "{err}"
    );
}
