//! Links over loopback: address forms, MAVLink 1 and 2, malformed input, tlogs, signing, TCP.

mod common;

use std::time::Duration;

use common::*;
use swarmsign::mav::command::CommandError;
use swarmsign::mav::frame::{encode_v1, encode_v2, Decoder};
use swarmsign::mav::link::{Link, LinkAddress, LinkConfig, Signing, UdpPeer};
use swarmsign::mav::signing::SigningKey;
use swarmsign::mav::tlog::read_tlog;
use swarmsign::mav::vehicle::{companion_heartbeat, Vehicle, VehicleError};
use swarmsign::mav::{Flavour, MavMessage};
use swarmsign::sim::{self, SimConfig};

fn header(sys: u32, comp: u8) -> mavlink::MavHeader {
    mavlink::MavHeader {
        system_id: sys,
        component_id: comp,
        sequence: 0,
    }
}

#[tokio::test(start_paused = true)]
async fn udpin_answers_the_last_sender_and_accepts_mavlink_1() {
    limited(async {
        let a = Link::open(LinkConfig::new("udpin:127.0.0.1:0".parse().unwrap()))
            .await
            .unwrap();
        let port = a.local_addr().unwrap().port();
        // Before anyone spoke, udpin cannot send: counted, not an error.
        a.send(companion_heartbeat()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(a.stats().dropped_no_peer, 1);

        let b = Link::open(LinkConfig::new(
            format!("udpout:127.0.0.1:{port}").parse().unwrap(),
        ))
        .await
        .unwrap();
        let mut sa = a.subscribe();
        let mut sb = b.subscribe();
        // A MAVLink 1 frame, raw.
        b.send_raw(encode_v1(header(7, 8), &companion_heartbeat()).unwrap())
            .await
            .unwrap();
        let r = sa
            .recv(Duration::from_secs(2))
            .await
            .expect("v1 frame arrives");
        assert_eq!(r.frame.version, mavlink::MavlinkVersion::V1);
        assert_eq!(
            (r.frame.header.system_id, r.frame.header.component_id),
            (7, 8)
        );
        // Now a knows its peer and answers in MAVLink 2.
        a.send(companion_heartbeat()).await.unwrap();
        let r = sb.recv(Duration::from_secs(2)).await.expect("reply");
        assert_eq!(r.frame.version, mavlink::MavlinkVersion::V2);
        assert_eq!(r.frame.header.component_id, 191);
        // Every receive has a timeout.
        let t0 = tokio::time::Instant::now();
        assert!(sb.recv(Duration::from_millis(100)).await.is_err());
        let waited = t0.elapsed();
        assert!(
            waited >= Duration::from_millis(100) && waited < Duration::from_millis(150),
            "{waited:?}"
        );
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn random_bytes_on_the_link_are_counted_and_skipped() {
    limited(async {
        let (sim, v) = connected(Flavour::Px4).await;
        let mut rng = fastrand::Rng::with_seed(7);
        // Garbage both ways: pure noise, noise with start bytes, a frame with a broken CRC, a frame
        // with an unknown message id, and a truncated frame.
        let good = encode_v2(header(1, 191), &companion_heartbeat(), None);
        let mut bad_crc = good.clone();
        let n = bad_crc.len();
        bad_crc[n - 2] ^= 0x5A;
        let mut unknown = good.clone();
        unknown[7..10].copy_from_slice(&[0xEE, 0xEE, 0x00]);
        for i in 0..200 {
            let mut junk: Vec<u8> = (0..rng.usize(1..300)).map(|_| rng.u8(..)).collect();
            if i % 3 == 0 {
                junk[0] = 0xFD;
            }
            v.link().send_raw(junk.clone()).await.unwrap();
            sim.link().send_raw(junk).await.unwrap();
        }
        for f in [bad_crc, unknown, good[..good.len() - 3].to_vec()] {
            v.link().send_raw(f.clone()).await.unwrap();
            sim.link().send_raw(f).await.unwrap();
        }
        // Both ends still work.
        v.arm().await.expect("commands still work");
        v.wait_for(Duration::from_secs(2), |s| s.armed == Some(true))
            .await
            .expect("telemetry still flows");
        for stats in [sim.link_stats().rx, v.link().stats().rx] {
            assert!(stats.garbage_bytes > 1000, "{stats:?}");
            assert!(stats.crc_errors >= 1, "{stats:?}");
            assert!(stats.unknown_messages >= 1, "{stats:?}");
            assert!(stats.frames > 3, "{stats:?}");
        }
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn tlog_records_every_frame_in_and_out() {
    limited(async {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight.tlog");
        let sim = sim::spawn(SimConfig::new(Flavour::ArduPilot))
            .await
            .unwrap();
        let mut cfg = companion_config(&sim);
        cfg.link.tlog = Some(path.clone());
        let v = Vehicle::connect(cfg).await.unwrap();
        v.arm().await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let stats = v.link().stats();
        drop(v);
        tokio::time::sleep(Duration::from_millis(100)).await;
        let recs = read_tlog(&path).unwrap();
        assert!(
            recs.len() as u64 >= stats.rx.frames + stats.frames_out - 2,
            "{} records, {stats:?}",
            recs.len()
        );
        assert!(
            recs.windows(2).all(|w| w[0].0 <= w[1].0),
            "timestamps in order"
        );
        let now_us = swarmsign::mav::tlog::now_us();
        assert!(recs
            .iter()
            .all(|(t, _)| *t <= now_us && now_us - *t < 60_000_000));
        let mut d = Decoder::new();
        let mut ours = 0;
        let mut theirs = 0;
        let mut acked = false;
        for (_, raw) in &recs {
            for f in d.push(raw) {
                match f.header.component_id {
                    191 => ours += 1,
                    1 => theirs += 1,
                    _ => {}
                }
                acked |= matches!(f.msg, MavMessage::COMMAND_ACK(_));
            }
        }
        assert_eq!(d.stats().crc_errors + d.stats().garbage_bytes, 0);
        assert!(
            ours > 0 && theirs > 0 && acked,
            "ours {ours}, theirs {theirs}"
        );
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn signing_required_drops_unsigned_and_wrongly_signed_frames() {
    limited(async {
        let key = SigningKey::from_text("swarmsign test key").unwrap();
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.signing = Signing::Required(key.clone());
        cfg.udp_peer = Some(UdpPeer::Last); // several companions in turn
        let sim = sim::spawn(cfg).await.unwrap();

        // The right key: everything works.
        let mut c = companion_config(&sim);
        c.link.signing = Signing::Required(key.clone());
        let v = Vehicle::connect(c)
            .await
            .expect("signed companion connects");
        v.arm().await.expect("signed arm");
        drop(v);

        // No key: the companion hears the (signed) autopilot, but the sim drops its commands.
        let mut c = companion_config(&sim);
        c.command.attempts = 2;
        c.command.ack_timeout = Duration::from_millis(150);
        // connect() succeeds (it only listens; its rate requests are dropped, which it logs), but
        // every command it sends is dropped by the sim and times out.
        let v = Vehicle::connect(c)
            .await
            .expect("hears the signed autopilot");
        let armed = v.arm().await;
        assert!(
            matches!(armed, Err(CommandError::TimedOut { .. })),
            "{armed:?}"
        );
        assert!(sim.link_stats().rx.unsigned_dropped > 0);
        drop(v);

        // The wrong key: the companion drops the autopilot's frames, the sim drops the companion's.
        let mut c = companion_config(&sim);
        c.connect_timeout = Duration::from_millis(1500);
        c.link.signing = Signing::Required(SigningKey::from_text("wrong").unwrap());
        let v = Vehicle::connect(c).await;
        assert!(matches!(v, Err(VehicleError::NoHeartbeat(_))), "{v:?}");
        assert!(sim.link_stats().rx.bad_signature > 0);

        // A replayed signed frame is dropped too.
        let link = {
            let mut lc = LinkConfig::new(sim.companion_address());
            lc.signing = Signing::Required(key.clone());
            Link::open(lc).await.unwrap()
        };
        let mut signer = swarmsign::mav::signing::Signer::new(key, 9);
        let frame = encode_v2(header(1, 191), &companion_heartbeat(), Some(&mut signer));
        link.send_raw(frame.clone()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
        let before = sim.link_stats().rx.bad_signature;
        link.send_raw(frame).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert_eq!(sim.link_stats().rx.bad_signature, before + 1);
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn tcp_link_to_a_tcpin_sim() {
    limited(async {
        let mut cfg = SimConfig::new(Flavour::ArduPilot);
        cfg.listen = LinkAddress::TcpIn("127.0.0.1:0".into());
        let sim = sim::spawn(cfg).await.unwrap();
        assert!(matches!(sim.companion_address(), LinkAddress::TcpOut(_)));
        let v = Vehicle::connect(companion_config(&sim))
            .await
            .expect("tcp connect");
        v.arm().await.expect("arm over tcp");
        let p = v
            .params()
            .read("GUID_TIMEOUT")
            .await
            .expect("param over tcp");
        assert_eq!(p.value, 3.0);
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn bad_addresses_and_closed_ports_fail_cleanly() {
    limited(async {
        assert!(sim::spawn({
            let mut c = SimConfig::new(Flavour::Px4);
            c.listen = "tcpout:127.0.0.1:9".parse().unwrap();
            c
        })
        .await
        .is_err());
        // Nothing listens: connect gives up after its timeout with a typed error.
        let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = sock.local_addr().unwrap().port();
        drop(sock);
        let mut c = swarmsign::mav::vehicle::VehicleConfig::new(LinkConfig::new(
            format!("udpout:127.0.0.1:{port}").parse().unwrap(),
        ));
        c.connect_timeout = Duration::from_millis(400);
        assert!(matches!(
            Vehicle::connect(c).await,
            Err(VehicleError::NoHeartbeat(_))
        ));
        let r = Link::open(LinkConfig::new(
            "serial:/dev/does-not-exist:57600".parse().unwrap(),
        ))
        .await;
        assert!(r.is_err());
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn px4_keeps_its_first_udp_peer_ardupilot_follows_the_last() {
    limited(async {
        for (flavour, second_heard) in [(Flavour::Px4, false), (Flavour::ArduPilot, true)] {
            let (_sim, first) = connected(flavour).await;
            let sim_addr = _sim.companion_address();
            // The first companion goes away (a restart gets a new ephemeral port).
            drop(first);
            let mut c = swarmsign::mav::vehicle::VehicleConfig::new(LinkConfig::new(sim_addr));
            c.connect_timeout = Duration::from_millis(2500);
            let second = Vehicle::connect(c).await;
            assert_eq!(second.is_ok(), second_heard, "{flavour:?}: {second:?}");
        }
    })
    .await
}

#[tokio::test(start_paused = true)]
async fn a_udpout_sim_speaks_first_to_a_udpin_companion() {
    limited(async {
        // The PX4 SITL arrangement: the autopilot sends to the companion's fixed port.
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let mut cfg = SimConfig::new(Flavour::Px4);
        cfg.listen = format!("udpout:127.0.0.1:{port}").parse().unwrap();
        let sim = sim::spawn(cfg).await.unwrap();
        assert_eq!(
            sim.companion_address(),
            LinkAddress::UdpIn(format!("127.0.0.1:{port}"))
        );
        let v = Vehicle::connect(companion_config(&sim))
            .await
            .expect("udpin companion hears the sim");
        v.arm().await.expect("and is answered");
    })
    .await
}

/// On the wall clock: a pty delivers its bytes through the kernel's own work queue, later than a
/// paused clock would wait.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wall_clock_serial_link_over_a_pseudo_terminal() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_serial::SerialPort;
    limited(async {
        // A pty pair stands in for the autopilot's UART: we open the slave by name, as a user would.
        let (mut master, slave) = tokio_serial::SerialStream::pair().expect("pty pair");
        let name = slave.name().expect("pty name");
        let link = Link::open(LinkConfig::new(
            format!("serial:{name}:57600").parse().unwrap(),
        ))
        .await
        .expect("open serial");
        let mut sub = link.subscribe();
        // Autopilot -> companion: a MAVLink 1 heartbeat split across two writes.
        let hb = encode_v1(header(1, 1), &companion_heartbeat()).unwrap();
        master.write_all(&hb[..5]).await.unwrap();
        master.write_all(&hb[5..]).await.unwrap();
        let r = sub
            .recv(Duration::from_secs(2))
            .await
            .expect("frame over serial");
        assert_eq!(r.frame.header.system_id, 1);
        // Companion -> autopilot.
        link.send(companion_heartbeat()).await.unwrap();
        let mut buf = [0u8; 64];
        let n = tokio::time::timeout(Duration::from_secs(2), master.read(&mut buf))
            .await
            .expect("bytes in time")
            .unwrap();
        let frames = Decoder::new().push(&buf[..n]);
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].header.component_id, 191);
        drop(slave);
    })
    .await
}
