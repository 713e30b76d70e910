//! `swarmsign plan` end to end: verdicts, files, and clear refusals of bad input.

mod common;

use common::swarmsign;

#[test]
fn star_is_accepted_with_csv_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("star.csv");
    let svg = dir.path().join("star.svg");
    let (code, out, err) = swarmsign(&[
        "plan",
        "--shape",
        "star",
        "--size",
        "0.8",
        "--normal",
        "0,1,0",
        "--duration",
        "6",
        "--csv",
        csv.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("verdict  ACCEPTED"), "{out}");
    for name in [
        "peak thrust",
        "peak body rate",
        "peak speed",
        "fence clearance",
    ] {
        assert!(out.contains(name), "missing {name}: {out}");
    }
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert!(lines.next().unwrap().starts_with("t_s,x_m,y_m,z_m,vx_m_s"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 601, "6 s at 100 Hz, both ends");
    assert!((rows.last().unwrap()[0] - 6.0).abs() < 1e-9);
    assert!(rows.iter().all(|r| r.len() == 15));
    // The plane normal is east (y): every sample lies in the plane y = 0.
    assert!(rows.iter().all(|r| r[2].abs() < 1e-9));
    let doc = std::fs::read_to_string(&svg).unwrap();
    assert!(doc.starts_with("<svg") && doc.contains("polyline"));
}

#[test]
fn fast_large_circle_is_refused_with_the_binding_limit_and_a_feasible_duration() {
    let (code, out, _) = swarmsign(&[
        "plan",
        "--shape",
        "circle",
        "--size",
        "1",
        "--normal",
        "0,1,0",
        "--duration",
        "3",
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("verdict  REFUSED"), "{out}");
    assert!(
        out.contains("peak body rate") && out.contains("exceeds 220.000 deg/s by"),
        "{out}"
    );
    assert!(
        out.contains("dynamically feasible with a duration of"),
        "{out}"
    );
}

#[test]
fn kineme_crossing_the_fence_is_refused() {
    // Centred 1.6 m north in a box that ends at 2 m with a 0.3 m margin: a 0.8 m square sticks out.
    let (code, out, _) = swarmsign(&[
        "plan",
        "--shape",
        "square",
        "--size",
        "0.8",
        "--normal",
        "0,1,0",
        "--duration",
        "8",
        "--centre",
        "1.6,0,-1.25",
    ]);
    assert_eq!(code, 2, "{out}");
    assert!(out.contains("leaves the fence"), "{out}");
    // told by how far the kineme lies outside, not by the first crossing's 0.000 m
    let by: f64 = out
        .split("by up to ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no 'by up to X m' in {out}"));
    assert!(by > 0.05, "{out}");
}

#[test]
fn bad_input_gets_a_clear_message_and_exit_1() {
    let cases: [(&[&str], &str); 6] = [
        (
            &[
                "plan",
                "--shape",
                "hexagon",
                "--size",
                "1",
                "--normal",
                "0,1,0",
                "--duration",
                "6",
            ],
            "unknown shape 'hexagon'",
        ),
        (
            &[
                "plan",
                "--shape",
                "star",
                "--size",
                "1",
                "--normal",
                "0,0,0",
                "--duration",
                "6",
            ],
            "normal must be a non-zero",
        ),
        (
            &[
                "plan",
                "--shape",
                "star",
                "--size",
                "-1",
                "--normal",
                "0,1,0",
                "--duration",
                "6",
            ],
            "size must be a positive",
        ),
        (
            &[
                "plan",
                "--shape",
                "star",
                "--size",
                "1",
                "--normal",
                "0,1,0",
                "--duration",
                "-2",
            ],
            "duration must be a positive",
        ),
        (
            &[
                "plan",
                "--shape",
                "star",
                "--size",
                "1",
                "--normal",
                "0,1",
                "--duration",
                "6",
            ],
            "three comma-separated",
        ),
        (
            &[
                "plan",
                "--shape",
                "star",
                "--normal",
                "0,1,0",
                "--duration",
                "6",
            ],
            "missing --size",
        ),
    ];
    for (args, expected) in cases {
        let (code, out, err) = swarmsign(args);
        assert_eq!(code, 1, "{args:?}: {out}{err}");
        assert!(err.contains(expected), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn unknown_config_keys_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.toml");
    std::fs::write(&spec, "shape = \"heart\"\nsize_m = 0.5\nnormal = [0, 1, 0]\nduration_s = 6\ncentre_m = [0, 0, -1.2]\nspeed = 3\n").unwrap();
    let (code, _, err) = swarmsign(&["plan", "--spec", spec.to_str().unwrap()]);
    assert_eq!(code, 1);
    assert!(err.contains("spec.toml") && err.contains("speed"), "{err}");
    let vehicle = dir.path().join("vehicle.toml");
    let base = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/vehicles/default.toml"
    ))
    .unwrap();
    std::fs::write(&vehicle, format!("{base}\nrotor_count = 4\n")).unwrap();
    let (code, _, err) = swarmsign(&[
        "plan",
        "--shape",
        "star",
        "--size",
        "0.5",
        "--normal",
        "0,1,0",
        "--duration",
        "6",
        "--vehicle",
        vehicle.to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    assert!(
        err.contains("vehicle.toml") && err.contains("rotor_count"),
        "{err}"
    );
}

#[test]
fn spec_file_plans_like_the_flags() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.toml");
    std::fs::write(&spec, "shape = \"heart\"\nsize_m = 0.5\nnormal = [0, 1, 0]\nduration_s = 8\ncentre_m = [0, 0, -1.25]\n").unwrap();
    let (code_file, out_file, _) = swarmsign(&["plan", "--spec", spec.to_str().unwrap()]);
    let (code_flags, out_flags, _) = swarmsign(&[
        "plan",
        "--shape",
        "heart",
        "--size",
        "0.5",
        "--normal",
        "0,1,0",
        "--duration",
        "8",
    ]);
    assert_eq!((code_file, code_flags), (0, 0));
    let table = |s: &str| {
        s.lines()
            .filter(|l| l.contains("peak"))
            .map(str::to_string)
            .collect::<Vec<_>>()
    };
    assert_eq!(table(&out_file), table(&out_flags));
}
