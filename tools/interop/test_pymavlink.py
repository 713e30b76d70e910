"""Interoperability: drive `swarmsign sim` with pymavlink, an independent MAVLink implementation.

Covers heartbeat and custom_mode encoding, the parameter protocol, arming, takeoff, setpoints and
OFFBOARD/GUIDED, MAVLink 2 signing, the `params check` CLI, and reading our `.tlog` files back.

Run:  bash tools/setup.sh && cargo build && .venv/bin/python -m pytest tools/interop -q
The binary is taken from $SWARMSIGN_BIN, else target/debug/swarmsign (built if missing).
"""

import os
import subprocess
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"  # pymavlink speaks MAVLink 2 only when this is set before import

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from simproc import REPO, Sim, binary  # noqa: E402

M = mavutil.mavlink


@pytest.fixture
def sim_factory(tmp_path):
    sims = []

    def make(flavour, extra=()):
        s = Sim(tmp_path, flavour, extra)
        sims.append(s)
        return s

    yield make
    for s in sims:
        s.stop()


def connect(sim: Sim, key: bytes | None = None):
    mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.port}", source_system=245,
                                     source_component=M.MAV_COMP_ID_MISSIONPLANNER)
    if key is not None:
        mav.setup_signing(key, sign_outgoing=True)
    return mav


def gcs_heartbeat(mav):
    mav.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def wait_heartbeat(mav, timeout=5.0):
    end = time.time() + timeout
    while time.time() < end:
        gcs_heartbeat(mav)  # udpin sims answer only peers that spoke
        m = mav.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 1:
            return m
    raise AssertionError("no autopilot heartbeat")


def command(mav, cmd, *params, timeout=3.0):
    p = list(params) + [0.0] * (7 - len(params))
    mav.mav.command_long_send(1, 1, cmd, 0, *p)
    end = time.time() + timeout
    while time.time() < end:
        ack = mav.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == cmd:
            return ack.result
    return None


def read_param(mav, name, timeout=3.0):
    mav.mav.param_request_read_send(1, 1, name.encode(), -1)
    end = time.time() + timeout
    while time.time() < end:
        m = mav.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is not None and m.param_id == name:
            return m
    return None


def wait_for(mav, msg_type, cond, timeout):
    end = time.time() + timeout
    while time.time() < end:
        m = mav.recv_match(type=msg_type, blocking=True, timeout=0.5)
        if m is not None and cond(m):
            return m
    return None


def stream_setpoints(mav, x, y, z, seconds, type_mask):
    end = time.time() + seconds
    while time.time() < end:
        mav.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, type_mask,
                                                   x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)
        mav.recv_match(blocking=False)
        time.sleep(0.05)


class Streamer:
    """Send a setpoint at 20 Hz from a thread while the test reads (PX4 leaves OFFBOARD when they stop)."""

    def __init__(self, mav, x, y, z, type_mask):
        import threading
        self.stop_flag = threading.Event()

        def run():
            while not self.stop_flag.is_set():
                mav.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, type_mask,
                                                           x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)
                time.sleep(0.05)

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def stop(self):
        self.stop_flag.set()
        self.thread.join(timeout=2)


def read_tlog(path: Path):
    """Every message pymavlink decodes from one of our .tlog files."""
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    msgs = []
    while True:
        m = log.recv_match()
        if m is None:
            break
        msgs.append(m)
    return msgs


def test_px4_heartbeat_params_arm_takeoff_offboard(sim_factory):
    sim = sim_factory("px4")
    mav = connect(sim)
    hb = wait_heartbeat(mav)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert (hb.custom_mode >> 16) & 0xFF == 3  # POSCTL
    assert mav.mavlink20()

    p = read_param(mav, "COM_OF_LOSS_T")
    assert p is not None and abs(p.param_value - 1.0) < 1e-6
    assert p.param_type == M.MAV_PARAM_TYPE_REAL32

    assert command(mav, M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_TEMPORARILY_REJECTED  # no setpoints yet
    assert command(mav, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert wait_for(mav, "HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 3)
    assert command(mav, M.MAV_CMD_NAV_TAKEOFF, *([float("nan")] * 7)) == M.MAV_RESULT_ACCEPTED
    assert wait_for(mav, "LOCAL_POSITION_NED", lambda m: m.z < -1.0, 6)

    streamer = Streamer(mav, 0.5, 0.0, -1.5, 0x0800)
    try:
        time.sleep(1.3)
        assert command(mav, M.MAV_CMD_DO_SET_MODE, 1, 6) == M.MAV_RESULT_ACCEPTED
        hb = wait_for(mav, "HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == 6, 3)
        assert hb is not None, "heartbeat shows OFFBOARD"
        assert wait_for(mav, "LOCAL_POSITION_NED", lambda m: abs(m.x - 0.5) < 0.2, 5)
    finally:
        streamer.stop()
    # Setpoints stopped: after COM_OF_LOSS_T (1 s) PX4 leaves OFFBOARD (COM_OBL_RC_ACT 0 = Position).
    assert wait_for(mav, "HEARTBEAT", lambda m: (m.custom_mode >> 16) & 0xFF == 3, 4)
    sim.stop()

    msgs = read_tlog(sim.tlog)
    types = {m.get_type() for m in msgs}
    assert "BAD_DATA" not in types
    assert {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK", "PARAM_VALUE",
            "SET_POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"} <= types
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 120


def test_ardupilot_guided_mode_and_param_set(sim_factory):
    sim = sim_factory("ardupilot")
    mav = connect(sim)
    hb = wait_heartbeat(mav)
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert command(mav, M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
    assert wait_for(mav, "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == 4, 3)
    # ArduPilot packs integers by C cast: 2 travels as 2.0.
    mav.mav.param_set_send(1, 1, b"FENCE_ACTION", 2.0, M.MAV_PARAM_TYPE_INT8)
    m = wait_for(mav, "PARAM_VALUE", lambda m: m.param_id == "FENCE_ACTION", 3)
    assert m is not None and m.param_value == 2.0
    assert command(mav, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert command(mav, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5) == M.MAV_RESULT_ACCEPTED
    stream_setpoints(mav, 1.0, 0.0, -1.5, 3.0, 0x0C00)
    assert wait_for(mav, "LOCAL_POSITION_NED", lambda m: m.x > 0.5, 5)


def test_signed_sim_accepts_pymavlink_signatures_and_drops_unsigned(sim_factory, tmp_path):
    key = bytes(range(32))
    key_file = tmp_path / "key.hex"
    key_file.write_text(key.hex() + "\n")
    sim = sim_factory("px4", ["--sign-key", str(key_file), "--udp-peer", "last"])
    unsigned = connect(sim)
    wait_heartbeat(unsigned)  # its heartbeats are signed; an unsigned peer can still read them
    assert command(unsigned, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=1.0) is None
    signed = connect(sim, key)
    wait_heartbeat(signed)
    assert command(signed, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_params_check_cli_and_its_tlog(sim_factory, tmp_path):
    sim = sim_factory("px4", ["--udp-peer", "last"])  # three clients in turn
    tlog = tmp_path / "companion.tlog"
    r = subprocess.run(
        [binary(), "params", "check", "--connect", f"udpout:127.0.0.1:{sim.port}",
         str(REPO / "firmware_params" / "px4_offboard.params"), "--tlog", str(tlog), "--timeout", "5"],
        capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stdout + r.stderr  # defaults differ from the file
    assert "COM_OBL_RC_ACT" in r.stdout
    r = subprocess.run(
        [binary(), "params", "apply", "--connect", f"udpout:127.0.0.1:{sim.port}",
         str(REPO / "firmware_params" / "px4_offboard.params"), "--timeout", "5"],
        capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    mav = connect(sim)
    wait_heartbeat(mav)
    p = read_param(mav, "COM_OBL_RC_ACT")
    # PX4 packs INT32 bytewise: the float's bits are the integer.
    assert p is not None and p.param_type == M.MAV_PARAM_TYPE_INT32
    import struct
    assert struct.unpack("<i", struct.pack("<f", p.param_value))[0] == 4
    msgs = read_tlog(tlog)
    assert any(m.get_type() == "PARAM_REQUEST_READ" and m.get_srcComponent() == 191 for m in msgs)
    assert any(m.get_type() == "PARAM_VALUE" for m in msgs)
