"""Interoperability: the ODOMETRY that `swarmsign mocap` sends, decoded by pymavlink.

pymavlink plays the autopilot, as PX4 or as ArduPilot: it sends its HEARTBEAT, answers TIMESYNC
with a boot clock of its own, asks the bridge's (only ArduPilot is answered) and collects the
ODOMETRY frames, while the test sends ROS-convention
(ENU, body FLU) poses to the bridge's UDP port at 50 Hz. Checked: the frames each firmware fuses
(PX4 LOCAL_NED, ArduPilot LOCAL_FRD; estimator VISION) and the ids, the position and attitude
turned into NED / FRD,
the covariance, the velocity (the source's, or the slope of its positions), the timestamps on the computer's monotonic clock, one ODOMETRY per pose at the source's
rate, and the reset counter on a jump.

Run:  bash tools/setup.sh && cargo build && .venv/bin/python -m pytest tools/interop -q
"""

import json
import math
import os
import socket
import subprocess
import time

import pytest

os.environ["MAVLINK20"] = "1"  # pymavlink speaks MAVLink 2 only when this is set before import

from pymavlink import mavutil  # noqa: E402
from simproc import binary, free_udp_port  # noqa: E402

M = mavutil.mavlink
BOOT_OFFSET_NS = 1_000 * 10**9  # the fake autopilot booted 1000 s before the test


def autopilot_clock_ns() -> int:
    return time.monotonic_ns() + BOOT_OFFSET_NS


@pytest.mark.parametrize("autopilot, frame", [
    (M.MAV_AUTOPILOT_PX4, M.MAV_FRAME_LOCAL_NED),
    (M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_FRAME_LOCAL_FRD),
], ids=["px4", "ardupilot"])
def test_bridge_odometry_content_rate_and_clock(autopilot, frame):
    ap_port, pose_port = free_udp_port(), free_udp_port()
    ap = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ap_port}", source_system=1,
                                    source_component=1)
    bridge = subprocess.Popen(
        [binary(), "mocap", "--connect", f"udpout:127.0.0.1:{ap_port}", "--udp",
         f"127.0.0.1:{pose_port}", "--mocap-frame", "enu", "--mocap-latency-ms", "0",
         "--duration", "12"],
        stderr=subprocess.PIPE, text=True)
    poses = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    odometry = []  # (message, this machine's monotonic clock at arrival, ns)
    try:
        # Answer TIMESYNC until the bridge has synced (it asks once a second), with a heartbeat
        # that says which firmware this is (udpin answers once the bridge has spoken).
        deadline = time.monotonic() + 5
        answered = 0
        while time.monotonic() < deadline and answered < 2:
            m = ap.recv_match(type="TIMESYNC", blocking=True, timeout=0.5)
            if m is not None and m.tc1 == 0:
                ap.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, autopilot, 0, 0, M.MAV_STATE_STANDBY)
                ap.mav.timesync_send(autopilot_clock_ns(), m.ts1)
                answered += 1
        assert answered >= 1, "the bridge sent no TIMESYNC request"
        # Ask the bridge for its clock, as both firmwares do. It answers ArduPilot (whose jitter
        # correction takes any steady clock) but not PX4: v1.16 then stamps each pose on its
        # arrival, instead of carrying the stamp with an offset that went stale in SITL.
        answer = None
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            asked = autopilot_clock_ns()
            ap.mav.timesync_send(0, asked)
            m = ap.recv_match(type="TIMESYNC", blocking=True, timeout=0.5)
            if m is not None and m.tc1 != 0 and m.ts1 == asked:
                answer = m
                break
            elif m is not None and m.tc1 == 0:
                ap.mav.timesync_send(autopilot_clock_ns(), m.ts1)
        if autopilot == M.MAV_AUTOPILOT_PX4:
            assert answer is None, "the bridge answered PX4's TIMESYNC"
        else:
            assert answer is not None, "the bridge did not answer ArduPilot's TIMESYNC"
        # 150 poses at 50 Hz: 1 m east, 2 m north, 0.5 m up, facing north (ENU yaw +90°);
        # after 100 poses the source jumps 1 m east (a re-acquisition).
        sent = 0
        for k in range(150):
            east = 1.0 + (1.0 if k >= 100 else 0.0) + 0.001 * k
            pose = {"t": k * 0.02, "p": [east, 2.0, 0.5],
                    "q": [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]}
            if k >= 50:  # from here the source measures velocity too (ENU, m/s)
                pose["v"] = [0.1, 0.2, 0.3]
            line = json.dumps(pose)
            poses.sendto((line + "\n").encode(), ("127.0.0.1", pose_port))
            sent += 1
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                m = ap.recv_match(blocking=True, timeout=max(0.0, end - time.monotonic()))
                if m is None:
                    continue
                if m.get_type() == "ODOMETRY":
                    odometry.append((m, time.monotonic_ns()))
                elif m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    ap.mav.timesync_send(autopilot_clock_ns(), m.ts1)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            m = ap.recv_match(type="ODOMETRY", blocking=True, timeout=0.1)
            if m is not None:
                odometry.append((m, time.monotonic_ns()))
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)
        poses.close()

    # one ODOMETRY per pose (none waited: the bridge had synced before the first pose)
    assert len(odometry) >= 0.95 * sent, f"{len(odometry)} ODOMETRY for {sent} poses"
    first, _ = odometry[0]
    assert first.frame_id == frame
    assert first.child_frame_id == M.MAV_FRAME_BODY_FRD
    # PX4 sends MOCAP to a topic EKF2 never reads; ArduPilot does not look
    assert first.estimator_type == M.MAV_ESTIMATOR_TYPE_VISION
    # ENU (1, 2, 0.5) is NED (2, 1, -0.5); facing north is the identity attitude in NED / FRD
    assert abs(first.x - 2.0) < 1e-4 and abs(first.y - 1.0) < 0.01 and abs(first.z + 0.5) < 1e-4
    assert abs(abs(first.q[0]) - 1.0) < 1e-4, first.q
    assert abs(first.pose_covariance[0] - 0.005**2) < 1e-9
    assert abs(first.pose_covariance[15] - math.radians(0.5) ** 2) < 1e-9
    assert first.pose_covariance[1] == 0.0
    assert math.isnan(first.velocity_covariance[0]) and math.isnan(first.vx)
    # a velocity in the body frame both firmwares read with child_frame_id BODY_FRD (facing north
    # the body's axes are NED's): the slope of the last positions where the source sends none
    # (east 1 mm a pose at 50 Hz: 0.05 m/s), the source's own where it sends one (ENU
    # (0.1, 0.2, 0.3) is NED (0.2, 0.1, -0.3)); none before there are three poses to fit
    by_pose = {round((m.y - 1.0) / 0.001): m for m, _ in odometry if m.y < 1.99}
    derived = [by_pose[k] for k in range(10, 45) if k in by_pose]
    measured = [by_pose[k] for k in range(60, 95) if k in by_pose]
    assert len(derived) > 30 and len(measured) > 30, (len(derived), len(measured))
    for v in derived:
        assert abs(v.vx) < 1e-3 and abs(v.vy - 0.05) < 2e-3 and abs(v.vz) < 1e-3, (v.vx, v.vy, v.vz)
    for v in measured:
        assert abs(v.vx - 0.2) < 1e-3 and abs(v.vy - 0.1) < 1e-3 and abs(v.vz + 0.3) < 1e-3, (v.vx, v.vy, v.vz)
    assert abs(measured[0].velocity_covariance[0] - 0.05**2) < 1e-9 and measured[0].velocity_covariance[1] == 0.0
    # stamped on the bridge's own clock, the computer's monotonic one (which it answers
    # ArduPilot's TIMESYNC with), within the loopback's few milliseconds
    lags_ms = [(arrived - m.time_usec * 1000) / 1e6 for m, arrived in odometry]
    assert all(-5.0 < lag < 50.0 for lag in lags_ms), (min(lags_ms), max(lags_ms))
    # at the source's rate
    stamps = [m.time_usec for m, _ in odometry]
    span_s = (stamps[-1] - stamps[0]) / 1e6
    rate = (len(stamps) - 1) / span_s
    assert 40.0 < rate < 60.0, rate
    # the jump raised the reset counter once
    resets = sorted({m.reset_counter for m, _ in odometry})
    assert resets == [0, 1], resets


def bridge_clock_minus_ours_ns(ap, exchanges: int = 5) -> tuple[int, int] | None:
    """As ArduPilot does, ask the bridge for its clock (TIMESYNC with tc1 0), answering its own requests
    meanwhile: (its clock less the test's monotonic one, the round trip) of the fastest of a few
    exchanges (on a loaded machine a slow answer says little), or None if it never answered."""
    best = None
    deadline = time.monotonic() + 8
    while time.monotonic() < deadline and exchanges > 0:
        asked = time.monotonic_ns()
        ap.mav.timesync_send(0, asked)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            m = ap.recv_match(type="TIMESYNC", blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.tc1 != 0 and m.ts1 == asked:
                now = time.monotonic_ns()
                sample = (m.tc1 - (asked + now) // 2, now - asked)
                best = sample if best is None or sample[1] < best[1] else best
                exchanges -= 1
                break
            if m.tc1 == 0:
                ap.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                      M.MAV_STATE_STANDBY)
                ap.mav.timesync_send(autopilot_clock_ns(), m.ts1)
    return best


def test_a_bridge_started_after_another_keeps_its_clock():
    """An autopilot that learns the bridge's clock from TIMESYNC carries ODOMETRY stamps with it.
    A bridge whose clock started at zero with its process made the next one (the next `fly` after
    `mocap`) look like a clock jump of the first one's age: in SITL PX4's filter took the jump for
    a drift, its offset ran 34 s off, EKF2 got poses stamped 34 s ahead and stopped fusing them,
    and the flight aborted in the air (docs/sitl/README.md, session 19). The bridge no longer
    answers PX4 (see the test above), but still stamps every pose and answers ArduPilot: two
    bridges one after the other must do it on one clock, the computer's monotonic one."""
    offsets = []
    for _ in range(2):
        ap_port = free_udp_port()
        ap = mavutil.mavlink_connection(f"udpin:127.0.0.1:{ap_port}", source_system=1,
                                        source_component=1)
        bridge = subprocess.Popen(
            [binary(), "mocap", "--connect", f"udpout:127.0.0.1:{ap_port}", "--udp",
             f"127.0.0.1:{free_udp_port()}", "--duration", "8"],
            stderr=subprocess.PIPE, text=True)
        try:
            offsets.append(bridge_clock_minus_ours_ns(ap))
        finally:
            bridge.terminate()
            bridge.wait(timeout=10)
            ap.close()
        time.sleep(1.0)  # the second starts a second or more after the first: a jump would show
    assert None not in offsets, offsets
    # the same clock in both processes, and the one this test reads (CLOCK_MONOTONIC): within
    # half the round trip of the fastest exchange, and 20 ms for the answer's own delay
    ms = [(o / 1e6, rtt / 1e6) for o, rtt in offsets]
    assert all(abs(o) < rtt / 2 + 20e6 for o, rtt in offsets), ms
