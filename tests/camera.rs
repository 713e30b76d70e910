//! The camera receiver (issue 28): frames rendered from a known pose stream, written to a real
//! folder, read back by `listen`'s frame source: the poses it reports are the transmitter's, and
//! frames that cannot be used are counted by kind, never a crash.

mod common;

use std::time::Duration;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use swarmsign::camera::film::{film, pose_at, FilmSettings, Filmed};
use swarmsign::camera::sequence::{FrameWriter, INDEX};
use swarmsign::camera::{CameraModel, GrayImage, Renderer, TagBitmap, TagMount};
use swarmsign::decoder::PoseSample;
use swarmsign::receiver::input::BadInput;
use swarmsign::receiver::sources::{self, Source, SourceEvent};
use tokio::sync::mpsc;
use tokio::time::Instant;

/// A transmitter 4 m ahead and `x` m to the right, nose away from the camera, flying a 0.3 m
/// circle in the camera's x-y plane while it yaws a little: 30 Hz for `secs`.
fn circling(secs: f64, x: f64) -> Vec<PoseSample> {
    let away = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0, //
        1.0, 0.0, 0.0,
    ));
    (0..=(secs * 30.0) as usize)
        .map(|k| {
            let t = 10.0 + k as f64 / 30.0;
            let a = t * 1.2;
            let yaw = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3 * (0.5 * t).sin());
            let q = UnitQuaternion::from_rotation_matrix(&(yaw * away));
            PoseSample::new(
                t,
                [x + 0.15 * a.cos(), 0.15 * a.sin() - 0.2, 4.0],
                [q.w, q.i, q.j, q.k],
            )
        })
        .collect()
}

async fn events(source: Source) -> Vec<SourceEvent> {
    let (tx, mut rx) = mpsc::channel(4096);
    let running = sources::start(&source, tx, Instant::now())
        .await
        .expect("source starts");
    let mut out = Vec::new();
    while let Some(ev) = tokio::time::timeout(Duration::from_secs(120), rx.recv())
        .await
        .expect("frames keep coming")
    {
        let end = ev == SourceEvent::End;
        out.push(ev);
        if end {
            break;
        }
    }
    running.task.abort();
    out
}

#[tokio::test]
async fn frames_become_each_transmitters_poses_and_bad_frames_are_counted() {
    common::limited(async {
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path().join("frames");
        let camera = CameraModel::default_receiver();
        let mount = TagMount::default();
        // two transmitters side by side, tags 5 and 8
        let streams = [(5, circling(2.0, -0.7)), (8, circling(2.0, 0.7))];
        let tags: Vec<TagBitmap> = streams
            .iter()
            .map(|(id, _)| TagBitmap::tag36h11(*id).unwrap())
            .collect();
        let filmed: Vec<Filmed> = streams
            .iter()
            .zip(&tags)
            .map(|((_, stream), tag)| Filmed { tag, stream })
            .collect();
        let renderer = Renderer::new(camera.clone(), mount.size_m);
        let mut w = FrameWriter::create(&frames).unwrap();
        let n = film(
            &filmed,
            &renderer,
            &mount,
            &FilmSettings::default(),
            3,
            |t, f| w.write(t, &f),
        )
        .unwrap();
        assert_eq!(n, 61);
        // four frames no estimator can use: an empty sky, a corrupt file, a missing one, a
        // frame of another size
        w.write(12.1, &renderer.render_scene(&[], &Default::default(), 1))
            .unwrap();
        w.write(12.2, &GrayImage::filled(320, 240, 100)).unwrap();
        w.finish().unwrap();
        std::fs::write(frames.join("corrupt.pgm"), b"P5\n640 480\n255\n\x00\x01").unwrap();
        std::fs::write(frames.join("corrupt.jpg"), b"\xFF\xD8\xFF\xDB\x00").unwrap();
        let index = std::fs::read_to_string(frames.join(INDEX)).unwrap();
        // every fifth frame a JPEG (quality 85), as a folder made by `ffmpeg ... f%05d.jpg` holds
        let mut lines: Vec<String> = index.lines().map(str::to_string).collect();
        for line in lines.iter_mut().skip(1).step_by(5).take(12) {
            let (file, t) = line.split_once(',').unwrap();
            let jpg = file.replace(".pgm", ".jpg");
            let frame = GrayImage::read_pgm(&frames.join(file)).unwrap();
            let bytes = swarmsign::camera::jpeg::encode_grey(&frame, 85).unwrap();
            std::fs::write(frames.join(&jpg), bytes).unwrap();
            std::fs::remove_file(frames.join(file)).unwrap();
            *line = format!("{jpg},{t}");
        }
        lines
            .extend(["corrupt.pgm,12.3", "missing.pgm,12.4", "corrupt.jpg,12.5"].map(String::from));
        std::fs::write(frames.join(INDEX), lines.join("\n") + "\n").unwrap();

        let evs = events(Source::Frames {
            dir: frames,
            camera,
            mount,
            tag_ids: Vec::new(),
            decimation: swarmsign::camera::estimate::DEFAULT_DECIMATION,
            realtime: false,
            keep_frames: 0,
        })
        .await;
        for (id, stream) in &streams {
            let poses: Vec<&PoseSample> = evs
                .iter()
                .filter_map(|e| match e {
                    SourceEvent::Pose {
                        neighbour, sample, ..
                    } if neighbour == id => Some(sample),
                    _ => None,
                })
                .collect();
            assert_eq!(
                poses.len(),
                61,
                "every rendered frame of transmitter {id} is read"
            );
            let (mut sq, mut turns) = (0.0, Vec::new());
            for p in &poses {
                let truth = pose_at(stream, p.t_s).unwrap();
                let d: f64 = (0..3)
                    .map(|k| (p.position_m[k] - truth.position_m[k]).powi(2))
                    .sum();
                sq += d;
                let q = |s: &PoseSample| {
                    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        s.quat_wxyz[0],
                        s.quat_wxyz[1],
                        s.quat_wxyz[2],
                        s.quat_wxyz[3],
                    ))
                };
                turns.push(q(p).angle_to(&q(&truth)).to_degrees());
            }
            let rms = (sq / poses.len() as f64).sqrt();
            assert!(rms < 0.03, "tag {id}: position RMS {rms:.4} m at 4 m");
            // a 0.2 m tag at 4 m is 28 px wide: its attitude is the noisy part (the tag
            // estimator's noise fit says 4.9 deg RMS at 4 m, docs/camera/), with a few frames
            // 10-16 deg off (the mirror pose); measured here 0.7 m off the axis: 6.9 deg RMS
            // and 6 of 61 frames above 10 deg for tag 5
            let turn_rms = (turns.iter().map(|x| x * x).sum::<f64>() / turns.len() as f64).sqrt();
            assert!(
                turn_rms < 8.0,
                "tag {id}: attitude RMS {turn_rms:.1} deg {turns:.1?}"
            );
            assert!(
                turns.iter().filter(|t| **t > 10.0).count() <= 10,
                "tag {id}: {turns:.1?}"
            );
        }
        let others = evs
            .iter()
            .filter(
                |e| matches!(e, SourceEvent::Pose { neighbour, .. } if ![5, 8].contains(neighbour)),
            )
            .count();
        assert_eq!(others, 0, "no pose of a tag not in view");
        let bad = |kind: BadInput| {
            evs.iter()
                .filter(|e| matches!(e, SourceEvent::Bad(k, _) if *k == kind))
                .count()
        };
        assert_eq!(bad(BadInput::NoTag), 1, "the empty sky");
        assert_eq!(
            bad(BadInput::BadFrame),
            4,
            "another size, corrupt, missing, a corrupt JPEG: {evs:?}"
        );
        assert_eq!(evs.last(), Some(&SourceEvent::End));
    })
    .await;
}

#[tokio::test]
async fn a_bad_calibration_or_folder_is_refused_before_any_frame() {
    let dir = tempfile::tempdir().unwrap();
    let mut camera = CameraModel::default_receiver();
    let source = |dir: &std::path::Path, camera: CameraModel| Source::Frames {
        dir: dir.to_path_buf(),
        camera,
        mount: TagMount::default(),
        tag_ids: Vec::new(),
        decimation: 1.0,
        realtime: false,
        keep_frames: 0,
    };
    let (tx, _rx) = mpsc::channel(16);
    let e = sources::start(
        &source(dir.path(), camera.clone()),
        tx.clone(),
        Instant::now(),
    )
    .await
    .unwrap_err();
    assert!(e.to_string().contains("frames.csv"), "{e}");
    FrameWriter::create(dir.path()).unwrap().finish().unwrap();
    camera.fx = -1.0;
    let e = sources::start(&source(dir.path(), camera), tx, Instant::now())
        .await
        .unwrap_err();
    assert!(e.to_string().contains("focal"), "{e}");
}

/// The whole receiver from pixels, through the CLI as a user runs it: a dry-run flight of the
/// shipped two-message script (an ideal vehicle), its true path observed noiselessly by two receivers 4 m south and
/// 0.9 m to either side, both looking north, which is what one receiver sees of two transmitters
/// flying it side by side 1.8 m apart; filmed into one sequence with tags 11 and 12, and
/// `listen --frames` decoding each transmitter's messages with the shipped model.
#[test]
fn a_flown_script_is_read_back_from_rendered_frames_of_two_transmitters() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let run = common::swarmsign_ok;
    // the pixels are under test, not the vehicle: its stray (PX4's, 0.085 m over 1 s) can carry
    // the 0.6 m star over its level's edge (read 0.68-0.69 m against 0.675 m)
    common::fly_two_messages_ideally(&p("flight"));
    for (east, name) in [("-0.9", "right.csv"), ("0.9", "left.csv")] {
        run(&[
            "observe",
            "--truth",
            &p("flight/sim_truth.csv"),
            &format!("--receiver=-4,{east},-1.3"),
            &format!("--facing=0,{east},-1.3"),
            "--noiseless",
            "--out",
            &p(name),
        ]);
    }
    let rendered = run(&[
        "camera",
        "render",
        "--poses",
        &p("right.csv"),
        "--poses",
        &p("left.csv"),
        "--out",
        &p("frames"),
        "--tag-id",
        "11",
        "--tag-id",
        "12",
    ]);
    assert!(rendered.contains("tag36h11 id 11, 12"), "{rendered}");
    let (code, stdout, stderr) = common::swarmsign(&[
        "listen",
        "--frames",
        &p("frames"),
        "--tract",
        "--mcap",
        &p("seen.mcap"),
        "--mcap-every",
        "300",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let reports: Vec<serde_json::Value> = stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .collect();
    for tag in [11, 12] {
        let words: Vec<(String, i64, String)> = reports
            .iter()
            .filter(|v| v["neighbour"] == tag)
            .map(|v| {
                let m = &v["meaning"];
                (
                    m["word"].as_str().unwrap_or("").to_string(),
                    m["level"].as_i64().unwrap_or(-1),
                    m["direction"].as_str().unwrap_or("").to_string(),
                )
            })
            .collect();
        assert_eq!(
            words,
            [
                ("orbit".to_string(), 2, "right".to_string()),
                ("alert".to_string(), 1, "up".to_string())
            ],
            "tag {tag}:\n{stdout}\n{stderr}"
        );
    }
    assert_eq!(reports.len(), 4, "{stdout}");
    assert!(
        !stderr.contains("no tag"),
        "every frame shows the tags: {stderr}"
    );
    // the two transmitters' windows came due together and ran as one batch each time
    let batched = stderr
        .lines()
        .find(|l| l.contains("batches"))
        .unwrap_or_else(|| panic!("listen says how it batched: {stderr}"));
    assert!(batched.contains("2 neighbours (11, 12)"), "{batched}");
    let count = |before: &str| -> u64 {
        let head = batched.split(before).next().unwrap();
        head.split_whitespace().last().unwrap().parse().unwrap()
    };
    let (windows, batches) = (count(" windows"), count(" batches"));
    assert!(
        batches * 2 <= windows + 2,
        "{windows} windows in {batches} batches: {batched}"
    );

    // what it saw and decoded, recorded as MCAP and read back
    let frames = std::fs::read_to_string(dir.path().join("frames").join(INDEX))
        .unwrap()
        .lines()
        .count()
        - 1;
    let bytes = std::fs::read(p("seen.mcap")).unwrap();
    let mut topics: std::collections::BTreeMap<String, (String, String, Vec<Vec<u8>>)> =
        Default::default();
    for m in mcap::MessageStream::new(&bytes).expect("an MCAP file") {
        let m = m.expect("a readable message");
        let schema = m.channel.schema.as_ref().expect("a schema");
        if m.channel.message_encoding == "protobuf" {
            assert_eq!(schema.encoding, "protobuf", "{}", m.channel.topic);
            assert!(!schema.data.is_empty(), "a descriptor set");
        }
        let entry = topics.entry(m.channel.topic.clone()).or_insert((
            schema.name.clone(),
            m.channel.message_encoding.clone(),
            Vec::new(),
        ));
        entry.2.push(m.data.to_vec());
    }
    let topic = |name: &str, schema: &str, encoding: &str| {
        let (s, e, data) = topics
            .get(name)
            .unwrap_or_else(|| panic!("{name}: {:?}", topics.keys()));
        assert_eq!((s.as_str(), e.as_str()), (schema, encoding), "{name}");
        data
    };
    let images = topic("/camera/image", "foxglove.CompressedImage", "protobuf");
    assert_eq!(
        images.len(),
        frames.div_ceil(300),
        "one frame in 300 of {frames}"
    );
    for im in images {
        let f = protobuf::fields(im);
        assert_eq!(protobuf::text(&f, 3), "jpeg");
        assert_eq!(protobuf::text(&f, 4), "camera");
        let frame = swarmsign::camera::jpeg::decode_grey(protobuf::bytes(&f, 2)).unwrap();
        assert_eq!((frame.width, frame.height), (640, 480));
        assert!(protobuf::bytes(&f, 2).len() < 640 * 480 / 3, "compressed");
    }
    let outlines = topic("/camera/tags", "foxglove.ImageAnnotations", "protobuf");
    assert_eq!(outlines.len(), images.len());
    for o in outlines {
        let f = protobuf::fields(o);
        let texts: Vec<String> = protobuf::all(&f, 3)
            .map(|t| protobuf::text(&protobuf::fields(t), 3))
            .collect();
        assert_eq!(texts, ["tag 11", "tag 12"]);
        let first = protobuf::fields(protobuf::all(&f, 2).next().expect("an outline"));
        assert_eq!(protobuf::all(&first, 3).count(), 4, "four corners");
        assert_eq!(protobuf::int(&first, 2), 2, "a LINE_LOOP");
    }
    for tag in [11, 12] {
        let poses = topic(
            &format!("/neighbours/{tag}/pose"),
            "foxglove.PoseInFrame",
            "protobuf",
        );
        assert_eq!(poses.len(), frames, "a pose of tag {tag} in every frame");
        // 4 m ahead, each on its side of the camera
        let f = protobuf::fields(&poses[0]);
        assert_eq!(protobuf::text(&f, 2), "camera");
        let pose = protobuf::fields(protobuf::bytes(&f, 3));
        let position = protobuf::fields(protobuf::bytes(&pose, 1));
        let (x, z) = (
            protobuf::double(&position, 1),
            protobuf::double(&position, 3),
        );
        assert!(
            (3.0..5.0).contains(&z) && (x > 0.0) == (tag == 11),
            "tag {tag}: x {x}, z {z}"
        );
    }
    let messages: Vec<serde_json::Value> = topic("/messages", "swarmsign.Report", "json")
        .iter()
        .map(|m| serde_json::from_slice(m).expect("JSON"))
        .collect();
    assert_eq!(messages.len(), 4);
    assert_eq!(
        messages.iter().filter(|m| m["neighbour"] == 11).count(),
        2,
        "{messages:?}"
    );
}

/// Enough of a protobuf reader to check the recording: each field's values by number.
mod protobuf {
    use std::collections::BTreeMap;

    pub enum Value<'a> {
        Varint(u64),
        Fixed64(u64),
        Bytes(&'a [u8]),
    }

    fn varint(data: &[u8], i: &mut usize) -> u64 {
        let (mut v, mut shift) = (0u64, 0);
        loop {
            let b = data[*i];
            *i += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b < 0x80 {
                return v;
            }
            shift += 7;
        }
    }

    pub fn fields(data: &[u8]) -> BTreeMap<u32, Vec<Value<'_>>> {
        let mut out: BTreeMap<u32, Vec<Value>> = BTreeMap::new();
        let mut i = 0;
        while i < data.len() {
            let key = varint(data, &mut i);
            let value = match key & 7 {
                0 => Value::Varint(varint(data, &mut i)),
                1 => {
                    i += 8;
                    Value::Fixed64(u64::from_le_bytes(data[i - 8..i].try_into().unwrap()))
                }
                2 => {
                    let n = varint(data, &mut i) as usize;
                    i += n;
                    Value::Bytes(&data[i - n..i])
                }
                w => panic!("wire type {w} is not written"),
            };
            out.entry((key >> 3) as u32).or_default().push(value);
        }
        out
    }

    pub fn all<'a>(
        f: &'a BTreeMap<u32, Vec<Value<'a>>>,
        n: u32,
    ) -> impl Iterator<Item = &'a [u8]> + 'a {
        f.get(&n).into_iter().flatten().map(move |v| match v {
            Value::Bytes(b) => *b,
            _ => panic!("field {n} is not length-delimited"),
        })
    }

    pub fn bytes<'a>(f: &'a BTreeMap<u32, Vec<Value<'a>>>, n: u32) -> &'a [u8] {
        all(f, n).next().unwrap_or_else(|| panic!("no field {n}"))
    }

    pub fn text(f: &BTreeMap<u32, Vec<Value<'_>>>, n: u32) -> String {
        String::from_utf8(bytes(f, n).to_vec()).unwrap()
    }

    pub fn int(f: &BTreeMap<u32, Vec<Value<'_>>>, n: u32) -> u64 {
        match f.get(&n).and_then(|v| v.first()) {
            Some(Value::Varint(v)) => *v,
            _ => panic!("no varint {n}"),
        }
    }

    pub fn double(f: &BTreeMap<u32, Vec<Value<'_>>>, n: u32) -> f64 {
        match f.get(&n).and_then(|v| v.first()) {
            Some(Value::Fixed64(bits)) => f64::from_bits(*bits),
            Some(Value::Varint(_)) | Some(Value::Bytes(_)) | None => panic!("no double {n}"),
        }
    }
}
