//! Message steps from the command line: `check` prints a script's expansion, `send` refuses what
//! a receiver could not read or the vehicle could not fly, and flies one message against the
//! simulated autopilot on loopback.

mod common;

use common::swarmsign;

#[test]
fn check_prints_each_message_steps_expansion() {
    let (code, out, err) = swarmsign(&["check", "configs/scripts/messages.toml"]);
    assert_eq!(code, 0, "{out}{err}");
    // receiver due south: its right is east; receiver east: up is up whatever its heading
    assert!(
        out.contains("step 2: message \"orbit 2 right\" = circle 0.75 m in 8.0 s, normal [0.00, 1.00, 0.00] NED"),
        "{out}"
    );
    assert!(out.contains("4.00 m away, bearing 180°"), "{out}");
    assert!(
        out.contains(
            "step 3: message \"alert 1 up\" = star 0.60 m in 8.0 s, normal [0.00, 0.00, -1.00] NED"
        ),
        "{out}"
    );
    assert!(out.contains("3.00 m away, bearing 90°"), "{out}");
    assert!(out.contains("verdict  FLYABLE"), "{out}");
}

#[test]
fn send_check_gives_the_receiver_either_way_and_refuses_with_the_reason() {
    let (code, out, err) = swarmsign(&[
        "send",
        "orbit",
        "2",
        "right",
        "--receiver-bearing",
        "200",
        "--receiver-range",
        "5",
        "--check",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("5.00 m away, bearing 200°"), "{out}");
    // beyond the codebook's 6 m
    let (code, out, _) = swarmsign(&[
        "send",
        "orbit",
        "2",
        "right",
        "--receiver",
        "-7,0,0",
        "--check",
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(
        out.contains("REFUSED at step 1")
            && out.contains("beyond the codebook's operating range of 6.0 m by 1.00 m"),
        "{out}"
    );
    // a kineme too fast for the vehicle names the duration that would fly
    let (code, out, _) = swarmsign(&[
        "send",
        "alert",
        "3",
        "up",
        "--receiver",
        "-4,0,0",
        "--duration",
        "2",
        "--check",
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("feasible with a duration of"), "{out}");
    // words, directions and sign-free shapes are checked before anything is planned
    let (code, _, err) = swarmsign(&[
        "send",
        "dance",
        "1",
        "up",
        "--receiver",
        "-4,0,0",
        "--check",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("unknown command word `dance`"), "{err}");
    let (code, _, err) = swarmsign(&[
        "send",
        "follow",
        "1",
        "left",
        "--receiver",
        "-4,0,0",
        "--check",
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("use `right`"), "{err}");
    let (code, _, err) = swarmsign(&["send", "orbit", "1", "right", "--check"]);
    assert_ne!(code, 0);
    assert!(err.contains("--receiver"), "{err}");
}

/// ArduPilot's GUIDED shaping flies a horizontal Lissajous figure wider than planned: the
/// 0.45 m one is sized to read right, and the plan says so. The 0.75 m one, sized for how the
/// receiver's fit reads ArduPilot's flight of it, asks more body rate than the limits allow in
/// 8 s: refused (exit 2) with the limit, by how much, and the duration that would do. (Read as a
/// width it was beyond the sizing's ±30 % and flown with a warning that receivers may misread
/// its level.)
#[test]
fn send_check_sizes_the_lissajous_figure_for_ardupilot_or_refuses_it() {
    let check = |level: &str| {
        swarmsign(&[
            "send",
            "regroup",
            level,
            "up",
            "--receiver",
            "-4,0,0",
            "--check",
            "--dry-run",
            "--flavour",
            "ardupilot",
        ])
    };
    let (code, small, err) = check("0");
    assert_eq!(code, 0, "{small}{err}");
    assert!(
        small.contains("so that the autopilot's response flies it at 0.45 m"),
        "{small}"
    );
    assert!(!small.contains("warning"), "{small}");
    let (code, large, err) = check("2");
    assert_eq!(code, 2, "{large}{err}");
    assert!(
        large.contains("peak body rate") && large.contains("feasible with a duration of"),
        "{large}{err}"
    );
}

#[test]
fn send_flies_one_message_against_the_simulated_autopilot() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log");
    let (code, out, err) = swarmsign(&[
        "send",
        "ok",
        "0",
        "toward",
        "--receiver",
        "-4,0,-1.3",
        "--hover",
        "1",
        "--dry-run",
        "--log-dir",
        log.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("takes off to 1.3 m first"), "{out}");
    assert!(out.contains("outcome      completed"), "{out}");
    // the flight log holds the kineme as planned and as flown
    let csv = std::fs::read_to_string(log.join("flight.csv")).unwrap();
    assert!(csv.lines().count() > 100, "{csv}");
    assert!(log.join("flight.tlog").metadata().unwrap().len() > 0);
}

#[test]
fn a_world_frame_listener_needs_its_cameras_attitude() {
    let dir = tempfile::tempdir().unwrap();
    let book = world_codebook(dir.path());
    let poses = dir.path().join("poses.jsonl");
    let lines: String = (0..60)
        .map(|k| {
            format!(
                "{{\"t\":{},\"p\":[0.1,0.0,4.0],\"q\":[1,0,0,0]}}\n",
                k as f64 / 30.0
            )
        })
        .collect();
    std::fs::write(&poses, lines).unwrap();
    let (p, b) = (poses.to_str().unwrap(), book.to_str().unwrap());
    let (code, _, err) = swarmsign(&["listen", "--replay", p, "--codebook", b]);
    assert_eq!(code, 1);
    assert!(
        err.contains("world frame") && err.contains("--attitude"),
        "{err}"
    );
    let (code, out, err) = swarmsign(&[
        "listen",
        "--replay",
        p,
        "--codebook",
        b,
        "--attitude",
        "0,0,90",
        "--camera-mount",
        "0,-10,0",
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(err.contains("from ") && err.contains("accepted"), "{err}");
}

/// The shipped codebook with its directions in the world frame, written into `dir`.
fn world_codebook(dir: &std::path::Path) -> std::path::PathBuf {
    let book = dir.join("world.toml");
    std::fs::write(
        &book,
        format!(
            "direction_frame = \"world\"\n{}",
            include_str!("../configs/codebook.toml")
        ),
    )
    .unwrap();
    book
}

#[test]
fn a_world_frame_message_is_a_broadcast_and_needs_no_receiver() {
    let dir = tempfile::tempdir().unwrap();
    let book = world_codebook(dir.path());
    let b = book.to_str().unwrap();
    let (code, out, err) = swarmsign(&["send", "orbit", "1", "east", "--codebook", b, "--check"]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(
        out.contains("normal [0.00, 1.00, 0.00] NED, for every receiver (world frame)"),
        "{out}"
    );
    // a receiver-frame direction is not one of the world frame's
    let (code, _, err) = swarmsign(&["send", "orbit", "1", "right", "--codebook", b, "--check"]);
    assert_eq!(code, 1);
    assert!(err.contains("north, south, east, west, up, down"), "{err}");
}

/// One exit-code contract for `check`, `fly` and `send`: 0 done, 2 refused or aborted, 1 bad
/// input. A flight its plan refuses exits 2 from `fly --dry-run` as from `check` (it was 1).
#[test]
fn a_flight_refused_before_arming_exits_2_from_fly_as_from_check() {
    let dir = tempfile::tempdir().unwrap();
    let script = dir.path().join("too_large.toml");
    std::fs::write(
        &script,
        "[flight]\nname = \"too large\"\nparams = \"skip\"\n\
         [[step]]\ntype = \"takeoff\"\nalt_m = 1.2\n\
         [[step]]\ntype = \"kineme\"\nshape = \"circle\"\nsize_m = 9.0\nnormal = [0, 1, 0]\nduration_s = 20\n",
    )
    .unwrap();
    let script = script.to_str().unwrap();
    let (code, out, err) = swarmsign(&["check", script]);
    assert_eq!(code, 2, "{out}{err}");
    let log_dir = dir.path().join("log");
    let (code, out, err) = swarmsign(&[
        "fly",
        "--dry-run",
        "--log-dir",
        log_dir.to_str().unwrap(),
        script,
    ]);
    assert_eq!(code, 2, "{out}{err}");
    assert!(
        err.contains("refused: flight refused before it started"),
        "{err}"
    );
    // the log folder says why, not only the terminal
    let journal = std::fs::read_to_string(log_dir.join("flight.txt")).unwrap();
    assert!(
        journal.contains("refused: flight refused before it started"),
        "{journal}"
    );
    // bad input stays 1
    let (code, _, err) = swarmsign(&["fly", "--dry-run", "no/such/script.toml"]);
    assert_eq!(code, 1, "{err}");
}

#[test]
fn a_companion_killed_mid_flight_leaves_what_it_flew_and_checked() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log");
    // On the wall clock, so that the flight is under way when it is killed.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_swarmsign"))
        .args([
            "fly",
            "--dry-run",
            "--realtime",
            "configs/scripts/one_square.toml",
        ])
        .arg("--log-dir")
        .arg(&log)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("binary runs");
    let csv = log.join("flight.csv");
    let rows = |path: &std::path::Path| {
        std::fs::read_to_string(path).map_or(0, |s| s.lines().count().saturating_sub(1))
    };
    // 2 s of setpoints at 20 Hz; a loaded machine gets a minute to reach them.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while rows(&csv) < 40 && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    child.kill().expect("SIGKILL"); // as a power cut or the OOM killer would end it
    let _ = child.wait();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,sp_x_m,sp_y_m,sp_z_m,x_m,y_m,z_m,error_m")
    );
    let flown: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!(flown.len() >= 40, "{} rows", flown.len());
    assert!(flown.iter().all(|r| r.len() == 8), "{text}");
    assert!(
        flown.windows(2).all(|w| w[1][0] >= w[0][0]),
        "time runs forward"
    );
    let journal = std::fs::read_to_string(log.join("flight.txt")).unwrap();
    assert!(journal.contains("preflight: "), "{journal}");
}

/// A flight's log cuts into its kinemes (segments.csv) and its true path reads back as the
/// receiver would see it (`observe`, then `listen --replay`): the path `tools/sitl/readback.py`
/// takes with a SITL's ground truth.
#[test]
fn a_dry_runs_true_path_reads_back_as_the_message_it_flew() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log");
    let (code, out, err) = swarmsign(&[
        "fly",
        "--dry-run",
        "configs/scripts/messages.toml",
        "--log-dir",
        log.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let segments = std::fs::read_to_string(log.join("segments.csv")).unwrap();
    let kinemes: Vec<Vec<&str>> = segments
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .filter(|c: &Vec<&str>| c[2].starts_with("kineme"))
        .collect();
    assert_eq!(kinemes.len(), 2, "{segments}");
    assert_eq!(kinemes[0][1], "2", "{segments}");
    // planned at the size the simulated PX4 flies at the orbit's 0.75 m (src/flight/sizing.rs)
    assert!(kinemes[0][2].starts_with("kineme circle 0.7"), "{segments}");
    let span = |c: &Vec<&str>| c[4].parse::<f64>().unwrap() - c[3].parse::<f64>().unwrap();
    assert!((span(&kinemes[0]) - 8.0).abs() < 0.2, "{segments}");
    // The orbit's receiver, as flight.txt places it (4 m south of the take-off spot).
    let journal = std::fs::read_to_string(log.join("flight.txt")).unwrap();
    let receiver = journal
        .lines()
        .find(|l| l.contains("step 2: message \"orbit 2 right\""))
        .and_then(|l| l.split("for the receiver at [").nth(1))
        .and_then(|l| l.split(']').next())
        .unwrap_or_else(|| panic!("{journal}"))
        .replace(' ', "");
    let poses = dir.path().join("poses.csv");
    let (code, out, err) = swarmsign(&[
        "observe",
        "--truth",
        log.join("sim_truth.csv").to_str().unwrap(),
        &format!("--receiver={receiver}"),
        "--out",
        poses.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    let (code, out, err) = swarmsign(&["listen", "--replay", poses.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    let start: f64 = kinemes[0][3].parse().unwrap();
    let read = out
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .find(|m| (m["start_s"].as_f64().unwrap() - start).abs() < 2.0)
        .unwrap_or_else(|| panic!("no reading near the orbit's start {start}: {out}"));
    assert_eq!(read["meaning"]["word"], "orbit", "{read}");
    assert_eq!(read["meaning"]["direction"], "right", "{read}");
    // bad input: a truth file without its header
    std::fs::write(dir.path().join("bad.csv"), "1,2,3\n").unwrap();
    let (code, _, err) = swarmsign(&[
        "observe",
        "--truth",
        dir.path().join("bad.csv").to_str().unwrap(),
        "--receiver=-4,0,-1",
        "--out",
        poses.to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("expected the header"), "{err}");
}
