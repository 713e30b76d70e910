#!/usr/bin/env python3
"""Real-firmware acceptance run for swarmsign: PX4 (SIH) or ArduPilot Copter SITL.

Starts the SITL itself (fresh), applies the repository's firmware_params/ files with
`swarmsign params apply`, reboots it, flies the acceptance flights with the swarmsign binary,
records everything (swarmsign's output and --log-dir, a pymavlink recorder on the GCS port that
logs the autopilot's heartbeat, STATUSTEXT and ground truth), and prints one table. The table
is also written as markdown and the raw figures as JSON (docs/sitl/ by default).

Not part of CI: it needs a SITL build of the firmware (see tools/sitl/README.md).

Examples (from the repository root):
  python tools/sitl/acceptance.py ardupilot --ardupilot ~/ardupilot --swarmsign target/release/swarmsign
  python tools/sitl/acceptance.py px4 --px4-build ~/PX4-Autopilot/build/px4_sitl_default
  python tools/sitl/acceptance.py px4 --only vision,takeover
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # decode MAVLink 2 extension fields (SIM_STATE.lat_int)
from pymavlink import mavutil  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
COMPANION_URL = "udpin:127.0.0.1:14540"
GCS_URL = "udpin:127.0.0.1:14550"
MOCAP_ADDR = ("127.0.0.1", 5005)
EARTH_R = 6378137.0

# ---------------------------------------------------------------------------------------------
# modes


def ap_mode_name(cm: int) -> str:
    names = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
             6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 15: "AUTOTUNE",
             16: "POSHOLD", 17: "BRAKE", 18: "THROW", 20: "GUIDED_NOGPS", 21: "SMART_RTL"}
    return names.get(cm, f"MODE{cm}")


def px4_mode_name(cm: int) -> str:
    main = (cm >> 16) & 0xFF
    sub = (cm >> 24) & 0xFF
    mains = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
    if main == 4:
        subs = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW",
                9: "PRECLAND", 10: "VTOL_TAKEOFF"}
        return "AUTO." + subs.get(sub, str(sub))
    return mains.get(main, f"MODE{main}.{sub}")


# ---------------------------------------------------------------------------------------------
# geometry


def ned_of(lat: float, lon: float, alt: float, ref: tuple[float, float, float]) -> tuple[float, float, float]:
    """Flat-earth NED (m) of a lat/lon (deg) / alt (m) point about ref (lat, lon, alt)."""
    lat0, lon0, alt0 = ref
    n = math.radians(lat - lat0) * EARTH_R
    e = math.radians(lon - lon0) * EARTH_R * math.cos(math.radians(lat0))
    return n, e, -(alt - alt0)


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except Exception as exc:  # pragma: no cover
        return f"uptime failed: {exc}"


def loadavg() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ---------------------------------------------------------------------------------------------
# recorder: the GCS link (pymavlink), and the ground-truth feeder for the vision bridge


class Segment:
    """Everything the recorder saw during one flight (receive times are wall clock, s)."""

    def __init__(self) -> None:
        self.modes: list[tuple[float, str, bool]] = []  # (t, mode, armed) on each change
        self.statustext: list[tuple[float, int, str]] = []
        self.truth: list[tuple[float, float, float, float]] = []  # (t, lat, lon, alt) ground truth
        self.lpos: list[tuple[float, float, float, float]] = []  # LOCAL_POSITION_NED (t, x, y, z)
        self.boot: list[tuple[float, float]] = []  # (t_rx, time_boot s) for clock mapping
        self.commands: list[dict] = []


class Recorder(threading.Thread):
    def __init__(self, firmware: str) -> None:
        super().__init__(daemon=True)
        self.firmware = firmware
        self.conn = mavutil.mavlink_connection(GCS_URL, source_system=255, source_component=190,
                                               dialect="ardupilotmega")
        self.lock = threading.Lock()
        self.send_lock = threading.Lock()
        self.stop_flag = False
        self.tlog = None
        self.seg: Segment | None = None
        self.mode = None
        self.armed = False
        self.last_hb = 0.0
        self.last_truth_t = 0.0
        self.last_truth_raw = None
        self.last_lpos = None
        self.origin = None  # (lat, lon, alt) of GPS_GLOBAL_ORIGIN
        self.health = 0
        self.gps_fix = 0
        self.truth_ref: tuple[float, float, float] | None = None
        self.feeder: Feeder | None = None
        self.last_request = 0.0
        self.last_gcs_hb = 0.0
        self.statustext_all: list[tuple[float, int, str]] = []
        self.acks: list[tuple[float, int, int]] = []

    # ---- control
    def begin(self, tlog_path: Path) -> Segment:
        with self.lock:
            if self.tlog:
                self.tlog.close()
            self.tlog = open(tlog_path, "wb")
            self.seg = Segment()
            if self.mode is not None:
                self.seg.modes.append((time.time(), self.mode, self.armed))
            return self.seg

    def end(self) -> Segment:
        with self.lock:
            seg = self.seg
            self.seg = None
            if self.tlog:
                self.tlog.close()
                self.tlog = None
            return seg

    def reset_link_state(self) -> None:
        with self.lock:
            self.mode = None
            self.armed = False
            self.last_hb = 0.0
            self.origin = None
            self.health = 0
            self.gps_fix = 0
            self.last_truth_t = 0.0
            self.last_request = 0.0

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        with self.send_lock:
            self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        if self.seg is not None:
            self.seg.commands.append({"t": time.time(), "cmd": cmd, "params": p})

    def set_mode(self, name: str) -> float:
        """Switches the mode as a pilot's GCS would; returns the send time."""
        t = time.time()
        if self.firmware == "ardupilot":
            cm = {"LOITER": 5, "LAND": 9, "GUIDED": 4, "BRAKE": 17}[name]
            self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, cm)
        else:
            main, sub = {"AUTO.LOITER": (4, 3), "AUTO.LAND": (4, 6), "POSCTL": (3, 0)}[name]
            self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)
        return t

    def land(self) -> None:
        if self.firmware == "ardupilot":
            self.set_mode("LAND")
        else:
            self.command(mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))

    def in_control_mode(self) -> bool:
        return self.mode in ("GUIDED", "OFFBOARD")

    # ---- loop
    def _requests(self, now: float) -> None:
        truth_id = 108 if self.firmware == "ardupilot" else 115  # SIM_STATE / HIL_STATE_QUATERNION
        with self.send_lock:
            if now - self.last_gcs_hb > 1.0:
                self.conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self.last_gcs_hb = now
            if self.last_hb and now - self.last_request > 3.0:
                self.last_request = now
                if now - self.last_truth_t > 1.0:
                    self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, truth_id, 20000, 0, 0, 0, 0, 0)
                    self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50000, 0, 0, 0, 0, 0)
                    if self.firmware == "ardupilot":
                        self.conn.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_ALL, 4, 1)
                        self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50000, 0, 0, 0, 0, 0)
                if self.origin is None:
                    self.conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 49, 0, 0, 0, 0, 0, 0)

    def run(self) -> None:
        while not self.stop_flag:
            now = time.time()
            try:
                self._requests(now)
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (ConnectionError, OSError):
                time.sleep(0.05)
                continue
            if msg is None:
                continue
            t = time.time()
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                continue
            with self.lock:
                if self.tlog:
                    self.tlog.write(struct.pack(">Q", int(t * 1e6)) + msg.get_msgbuf())
                self._handle(t, mtype, msg)

    def _handle(self, t: float, mtype: str, msg) -> None:
        seg = self.seg
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() == 191:
            return  # only the autopilot (the companion's heartbeats are routed here by ArduPilot)
        if mtype == "HEARTBEAT":
            if msg.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID or msg.type == mavutil.mavlink.MAV_TYPE_GCS:
                return
            mode = ap_mode_name(msg.custom_mode) if self.firmware == "ardupilot" else px4_mode_name(msg.custom_mode)
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if (mode, armed) != (self.mode, self.armed) and seg is not None:
                seg.modes.append((t, mode, armed))
            self.mode, self.armed, self.last_hb = mode, armed, t
        elif mtype == "STATUSTEXT":
            self.statustext_all.append((t, msg.severity, msg.text))
            if seg is not None:
                seg.statustext.append((t, msg.severity, msg.text))
        elif mtype == "COMMAND_ACK":
            self.acks.append((t, msg.command, msg.result))
        elif mtype == "SYS_STATUS":
            self.health = msg.onboard_control_sensors_health
        elif mtype == "GPS_RAW_INT":
            self.gps_fix = msg.fix_type
        elif mtype == "GPS_GLOBAL_ORIGIN":
            self.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        elif mtype == "LOCAL_POSITION_NED":
            self.last_lpos = (t, msg.x, msg.y, msg.z)
            if seg is not None:
                seg.lpos.append((t, msg.x, msg.y, msg.z))
                seg.boot.append((t, msg.time_boot_ms * 1e-3))
        elif mtype == "ATTITUDE":
            if seg is not None:
                seg.boot.append((t, msg.time_boot_ms * 1e-3))
        elif mtype in ("SIM_STATE", "HIL_STATE_QUATERNION"):
            if mtype == "SIM_STATE":
                lat = getattr(msg, "lat_int", 0) * 1e-7 or msg.lat * 1e-7
                lon = getattr(msg, "lon_int", 0) * 1e-7 or msg.lon * 1e-7
                alt = msg.alt
                q = [msg.q1, msg.q2, msg.q3, msg.q4]
                v = (msg.vn, msg.ve, msg.vd)
            else:
                lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
                q = list(msg.attitude_quaternion)
                v = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
            if lat == 0 and lon == 0:
                return
            self.last_truth_t = t
            if self.truth_ref is None:
                self.truth_ref = (lat, lon, alt)
            n, e, d = ned_of(lat, lon, alt, self.truth_ref)
            self.last_truth_raw = (t, lat, lon, alt)
            if seg is not None:
                seg.truth.append((t, lat, lon, alt))
            if self.feeder is not None:
                self.feeder.send(t, (n, e, d), q, v)


class Feeder:
    """Ground truth to the vision bridge: UDP JSON lines {"t", "p": [n, e, d], "q": [w, x, y, z]}
    and, with `velocity`, "v": [vn, ve, vd] (a mocap that measures velocities)."""

    def __init__(self, addr=MOCAP_ADDR, velocity: bool = False) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = addr
        self.velocity = velocity
        self.enabled = False
        self.sent = 0
        self.last_t = 0.0

    def send(self, t: float, p, q, v=None) -> None:
        if not self.enabled:
            return
        pose = {"t": round(t, 4), "p": [round(x, 4) for x in p], "q": [round(x, 6) for x in q]}
        if self.velocity and v is not None:
            pose["v"] = [round(x, 3) for x in v]
        line = json.dumps(pose)
        try:
            self.sock.sendto(line.encode(), self.addr)
            self.sent += 1
            self.last_t = t
        except OSError:
            pass


# ---------------------------------------------------------------------------------------------
# the SITL


class Sitl:
    def __init__(self, firmware: str, args, run_dir: Path) -> None:
        self.firmware = firmware
        self.args = args
        self.run_dir = run_dir
        self.proc: subprocess.Popen | None = None
        self.log_path: Path | None = None
        self.starts = 0

    @property
    def px4_build(self) -> Path:
        return Path(self.args.px4_build).resolve()

    def ulog_dir(self) -> Path:
        return self.px4_build / "rootfs" / "log"

    def start(self, clean: bool) -> None:
        self.starts += 1
        self.log_path = self.run_dir / f"sitl-{self.starts:02d}.log"
        out = open(self.log_path, "w")
        if self.firmware == "ardupilot":
            wd = self.run_dir / "ap"
            wd.mkdir(parents=True, exist_ok=True)
            if clean:
                (wd / "eeprom.bin").unlink(missing_ok=True)
            ap = Path(self.args.ardupilot).resolve()
            cmd = [str(ap / "build/sitl/bin/arducopter"), "--model", "quad", "--speedup", str(self.args.speedup),
                   "--defaults", str(ap / "Tools/autotest/default_params/copter.parm"), "-I0",
                   "--serial0", "udpclient:127.0.0.1:14550", "--serial1", "udpclient:127.0.0.1:14540"]
            env = os.environ.copy()
        else:
            wd = self.px4_build
            if clean:
                for p in (wd / "rootfs").glob("parameters*.bson"):
                    p.unlink()
                shutil.rmtree(wd / "rootfs" / "eeprom", ignore_errors=True)
            cmd = ["bin/px4", "-d", "-w", "rootfs", "-s", "etc/init.d-posix/rcS", str(wd / "etc")]
            env = os.environ.copy()
            env.update({"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim"})
            if self.args.speedup != 1:
                env["PX4_SIM_SPEED_FACTOR"] = str(self.args.speedup)
        self.cmd = cmd
        log(f"SITL start ({'clean' if clean else 'keeping parameters'}): {' '.join(cmd)}  [log {self.log_path}]")
        self.proc = subprocess.Popen(cmd, cwd=wd, env=env, stdout=out, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        self.t_start = time.time()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def kill9(self) -> float:
        t = time.time()
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(5)
        self.proc = None
        return t

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except Exception:
            return ""


# ---------------------------------------------------------------------------------------------
# flights


# After a takeover the pilot hovers this long (watching that swarmsign does not take control
# back), then lands.
PILOT_LANDS_AFTER_S = 5.0


@dataclass
class FlightSpec:
    name: str
    estimate: str  # gnss | vision
    argv: list[str]
    expected: str
    event: str | None = None  # takeover | kill_autopilot | kill_companion
    event_after_s: float = 8.0
    kind: str = "fly"  # fly | fence | informational
    takeoff_alt: float = 1.3  # the script's take-off height (m): ArduPilot's script control begins there
    restart_after: bool = False

    @property
    def key(self) -> str:
        return f"{self.name}@{self.estimate}"


def flight_specs(firmware: str, script: str | None = None) -> list[FlightSpec]:
    """The acceptance flights of `firmware`, and with `script` that flight script too (flight
    `script`, on every estimate the firmware's table flies), for experiments."""
    sq = ["fly", "configs/scripts/one_square.toml"]
    msgs = ["fly", "configs/scripts/messages.toml"]
    nine = ["fly", "configs/scripts/readback.toml"]
    send = ["send", "orbit", "2", "right", "--receiver", "-4,0,0", "--takeoff", "1.3"]
    # The brief's `send orbit 4 up` does not exist (levels 0..3); a 0.9 m vertical circle at 2.0 m
    # pokes 0.26 m through the lab fence's ceiling minus its margin.
    fence = ["send", "orbit", "3", "right", "--receiver", "-4,0,0", "--takeoff", "2.0"]
    loiter = "LOITER" if firmware == "ardupilot" else "AUTO.LOITER"
    land_mode = "LAND" if firmware == "ardupilot" else "AUTO.LAND"

    def common(est: str) -> list[FlightSpec]:
        return [
            FlightSpec("one_square", est, sq, "exit 0, landed, disarmed"),
            FlightSpec("messages" if est == "gnss" else "vision", est, msgs, "exit 0, landed, disarmed"),
            FlightSpec("send", est, send, "exit 0, landed, disarmed"),
            FlightSpec("fence", est, fence, "exit 2 before arming, says by how much; never armed", kind="fence"),
            FlightSpec("takeover", est, msgs,
                       f"pilot sets {loiter} 8 s into control: setpoints stop at once, never back to control, exit 2",
                       event="takeover", event_after_s=8.0, restart_after=False),
            FlightSpec("companion_killed", est, sq,
                       f"kill -9 swarmsign mid-kineme: firmware failsafe ({land_mode}), disarmed within 60 s",
                       event="kill_companion", event_after_s=6.0, restart_after=True, takeoff_alt=1.2),
            FlightSpec("autopilot_killed", est, msgs,
                       "kill -9 SITL 8 s into control: swarmsign reports the heartbeat gone, exits non-zero within 5 s",
                       event="kill_autopilot", event_after_s=8.0, restart_after=True),
            FlightSpec("readback", est, nine,
                       "exit 0, landed, disarmed (tools/sitl/readback.py then decodes its nine messages)",
                       takeoff_alt=1.4),
        ]

    if firmware == "ardupilot":
        specs = common("gnss")
        specs.append(FlightSpec("vision", "vision", msgs, "exit 0, landed, disarmed"))
        specs.append(FlightSpec("readback", "vision", nine, "exit 0, landed, disarmed (then read back)",
                                takeoff_alt=1.4))
    else:
        specs = common("vision")
        specs.append(FlightSpec("one_square", "gnss", sq,
                                "informational: exit 0, or exit 2 refused by the estimate gate / aborted and landed",
                                kind="informational"))
    if script:
        estimates = ["gnss", "vision"] if firmware == "ardupilot" else ["vision"]
        specs += [FlightSpec("script", est, ["fly", script], "exit 0, landed, disarmed", takeoff_alt=1.4)
                  for est in estimates]
    return specs


def select(specs: list[FlightSpec], only: str | None) -> list[FlightSpec]:
    if not only:
        return specs
    want = [w.strip() for w in only.split(",") if w.strip()]
    out = [s for s in specs if s.name in want or s.key in want]
    unknown = [w for w in want if not any(s.name == w or s.key == w for s in specs)]
    if unknown:
        sys.exit(f"unknown flight(s): {', '.join(unknown)}; known: {', '.join(s.key for s in specs)}")
    return out


# ---------------------------------------------------------------------------------------------
# the harness


class Harness:
    def __init__(self, args) -> None:
        self.args = args
        self.fw = args.firmware
        self.swarmsign = str(Path(args.swarmsign).resolve())
        stamp = time.strftime("%Y%m%d-%H%M%S")
        self.run_dir = Path(args.run_dir or f"/tmp/swarmsign-sitl/{self.fw}-{stamp}").resolve()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.sitl = Sitl(self.fw, args, self.run_dir)
        self.rec = Recorder(self.fw)
        self.feeder = Feeder(velocity=args.feed_velocity)
        self.rec.feeder = self.feeder
        self.rec.start()
        self.results: list[dict] = []
        self.sessions: list[dict] = []
        self.estimate = None
        self.boot_used = False

    # ---- swarmsign
    def run_swarmsign(self, argv: list[str], out_base: Path, timeout: float) -> dict:
        cmd = [self.swarmsign] + argv
        t0 = time.time()
        with open(f"{out_base}.stdout", "w") as so, open(f"{out_base}.stderr", "w") as se:
            p = subprocess.run(cmd, cwd=REPO, stdout=so, stderr=se, timeout=timeout)
        return {"cmd": " ".join(cmd), "rc": p.returncode, "wall_s": round(time.time() - t0, 2),
                "stdout": Path(f"{out_base}.stdout").read_text(errors="replace"),
                "stderr": Path(f"{out_base}.stderr").read_text(errors="replace")}

    # ---- readiness
    def wait_heartbeat(self, timeout: float) -> bool:
        t_end = time.time() + timeout
        while time.time() < t_end:
            if self.rec.last_hb > self.sitl.t_start and self.rec.mode is not None:
                return True
            if not self.sitl.alive():
                return False
            time.sleep(0.2)
        return False

    def wait_ready(self, vision: bool) -> dict:
        t0 = time.time()
        info = {"heartbeat": self.wait_heartbeat(60)}
        if not info["heartbeat"]:
            info["error"] = "no HEARTBEAT on the GCS port within 60 s"
            return info
        info["heartbeat_s"] = round(time.time() - self.sitl.t_start, 1)
        if self.fw == "ardupilot":
            if vision:
                # EKF3 on ExternalNav only initialises once poses come (in the flight's bridge);
                # give the IMU/EKF its boot time and the feeder's truth stream time to start.
                time.sleep(max(0.0, 25 - (time.time() - self.sitl.t_start)))
            else:
                t_end = time.time() + 120
                while time.time() < t_end:
                    prearm = self.rec.health & mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
                    if self.rec.origin is not None and self.rec.gps_fix >= 3 and prearm:
                        break
                    time.sleep(0.5)
                info["origin"] = self.rec.origin
                info["gps_fix"] = self.rec.gps_fix
                info["prearm_ok"] = bool(self.rec.health & mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK)
        else:
            t_end = time.time() + (20 if vision else 60)
            while time.time() < t_end:
                if "Ready for takeoff" in self.sitl.log_text():
                    info["ready_for_takeoff"] = True
                    break
                time.sleep(0.5)
            else:
                info["ready_for_takeoff"] = False
            time.sleep(3)
        info["ready_after_s"] = round(time.time() - self.sitl.t_start, 1)
        info["truth_stream"] = time.time() - self.rec.last_truth_t < 1.0
        log(f"SITL ready: {info}")
        return info

    def restart(self, clean: bool, vision: bool) -> dict:
        self.sitl.stop()
        self.rec.reset_link_state()
        time.sleep(1)
        self.sitl.start(clean)
        self.boot_used = False
        info = self.wait_ready(vision)
        if vision and not clean and self.args.vision_prime > 0:
            info["prime"] = self.prime_vision()
        return info

    def prime_vision(self) -> dict:
        """Runs the bridge alone (`swarmsign mocap`) for a while, as a mocap system that streams
        from power-on would, so that the EKF has fused the poses before the flight's bridge starts."""
        n = self.args.vision_prime
        base = self.run_dir / f"prime-{self.sitl.starts:02d}"
        origin = self.args.prime_origin
        if origin is None:
            origin = "47.397742,8.545594,0" if self.fw == "px4" else "none"
        if origin != "none":
            lat, lon, alt = (float(v) for v in origin.split(","))
            with self.rec.send_lock:
                self.rec.conn.mav.set_gps_global_origin_send(1, int(lat * 1e7), int(lon * 1e7), int(alt * 1e3), int(time.time() * 1e6))
            log(f"vision prime: SET_GPS_GLOBAL_ORIGIN {lat}, {lon}, {alt} m sent by the harness")
        argv = ["mocap", "--connect", COMPANION_URL, "--udp", f"{MOCAP_ADDR[0]}:{MOCAP_ADDR[1]}", "--duration", str(n)]
        log(f"vision prime: swarmsign {' '.join(argv)}")
        r = self.run_swarmsign(argv, base, n + 30)
        log(f"vision prime: rc {r['rc']}: {(r['stdout'] + r['stderr']).strip()[-300:]}")
        return {"cmd": r["cmd"], "rc": r["rc"], "out": (r["stdout"] + r["stderr"])[-2000:]}

    # ---- session
    def session(self, estimate: str) -> dict:
        vision = estimate == "vision"
        self.estimate = estimate
        sess = {"estimate": estimate, "uptime": uptime(), "loadavg": loadavg(), "t_start": time.time()}
        log(f"=== session {self.fw} {estimate}: {sess['uptime']}")
        self.feeder.enabled = vision
        self.rec.truth_ref = None  # the vision frame is defined by the first truth sample (on the ground)
        sess["ready_clean"] = self.restart(clean=True, vision=False if self.fw == "px4" else vision)
        files = ["firmware_params/px4_offboard.params"] if self.fw == "px4" else ["firmware_params/ardupilot_guided.parm"]
        if vision:
            files.append("firmware_params/px4_mocap.params" if self.fw == "px4" else "firmware_params/ardupilot_mocap.parm")
        files += list(self.args.extra_params or [])  # experiments: applied after the repository's files
        sess["params_apply"] = []
        sdir = self.run_dir / f"session-{estimate}"
        sdir.mkdir(exist_ok=True)
        for i, f in enumerate(files):
            r = self.run_swarmsign(["params", "apply", "--connect", COMPANION_URL, f], sdir / f"params-apply-{i}", 60)
            log(f"params apply {f}: rc {r['rc']}\n{r['stdout']}{r['stderr']}")
            sess["params_apply"].append(r)
        time.sleep(3)  # let the firmware write its parameter storage
        sess["ready_reboot"] = self.restart(clean=False, vision=vision)
        sess["params_check"] = []
        for i, f in enumerate(files):
            r = self.run_swarmsign(["params", "check", "--connect", COMPANION_URL, f], sdir / f"params-check-{i}", 60)
            log(f"params check {f}: rc {r['rc']}\n{r['stdout']}{r['stderr']}")
            sess["params_check"].append(r)
        sess["truth_ref"] = self.rec.truth_ref
        sess["sitl_cmd"] = " ".join(self.sitl.cmd)
        self.sessions.append(sess)
        return sess

    def ensure_sitl(self, vision: bool) -> None:
        if not self.sitl.alive():
            log("SITL not running: restarting it (parameters kept)")
            self.restart(clean=False, vision=vision)

    # ---- one flight
    def fly(self, spec: FlightSpec) -> dict:
        vision = spec.estimate == "vision"
        if self.fw == "px4" and self.boot_used and self.sitl.alive():
            # PX4 logs one ULog per boot (SDLOG_MODE all): one boot per flight gives each flight its
            # own closed ULog, and puts the vehicle back on its spawn point (inside the fence).
            self.restart(clean=False, vision=vision)
        self.ensure_sitl(vision)
        self.boot_used = True
        fdir = self.run_dir / spec.key.replace("@", "-")
        shutil.rmtree(fdir, ignore_errors=True)
        fdir.mkdir(parents=True)
        argv = list(spec.argv) + ["--connect", COMPANION_URL, "--log-dir", str(fdir / "log")]
        if vision:
            argv += ["--mocap-udp", f"{MOCAP_ADDR[0]}:{MOCAP_ADDR[1]}"]
        res = {"flight": spec.name, "estimate": spec.estimate, "key": spec.key, "firmware": self.fw,
               "expected": spec.expected, "kind": spec.kind, "uptime": uptime(), "loadavg": loadavg(),
               "cmd": " ".join([self.swarmsign] + argv), "dir": str(fdir), "notes": []}
        log(f"--- flight {spec.key}: {res['cmd']}   ({res['uptime']})")
        seg = self.rec.begin(fdir / "gcs.tlog")
        t0 = time.time()
        so, se = open(fdir / "swarmsign.stdout", "w"), open(fdir / "swarmsign.stderr", "w")
        proc = subprocess.Popen([self.swarmsign] + argv, cwd=REPO, stdout=so, stderr=se, start_new_session=True)
        control_since = None
        z_arm = None
        event_done = False
        ev = {}
        deadline = t0 + self.args.flight_timeout
        while proc.poll() is None:
            now = time.time()
            if now > deadline:
                res["notes"].append(f"harness timeout after {self.args.flight_timeout} s: swarmsign sent SIGINT")
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                break
            lp = self.rec.last_lpos
            if self.rec.armed and z_arm is None and lp is not None:
                z_arm = lp[3]
            if self.rec.armed and self.rec.in_control_mode() and control_since is None:
                # the script's control: PX4 enters OFFBOARD after its own takeoff; ArduPilot takes
                # off in GUIDED, and the script's setpoints begin once it is at the take-off height
                if self.fw == "px4" or (z_arm is not None and lp is not None and z_arm - lp[3] >= 0.9 * spec.takeoff_alt):
                    control_since = now
            if spec.event and not event_done and control_since and now - control_since >= spec.event_after_s:
                event_done = True
                if spec.event == "takeover":
                    mode = "LOITER" if self.fw == "ardupilot" else "AUTO.LOITER"
                    ev["t_command"] = self.rec.set_mode(mode)
                    ev["mode"] = mode
                    log(f"takeover: {mode} requested")
                elif spec.event == "kill_autopilot":
                    ev["t_kill"] = self.sitl.kill9()
                    log("autopilot killed (SIGKILL)")
                elif spec.event == "kill_companion":
                    ev["t_kill"] = time.time()
                    os.kill(proc.pid, signal.SIGKILL)
                    log("companion killed (SIGKILL)")
            if (spec.event == "takeover" and "t_land" not in ev and ev.get("t_command")
                    and now - ev["t_command"] >= PILOT_LANDS_AFTER_S):
                # The pilot lands while swarmsign still runs: on the bridge the vehicle flies on
                # its poses, and swarmsign keeps the bridge up until the vehicle is disarmed.
                ev["t_land"] = now
                res["notes"].append(f"{PILOT_LANDS_AFTER_S:.0f} s after the takeover the harness (as the pilot) commanded a landing")
                self.rec.land()
                log("takeover: the pilot lands")
            time.sleep(0.02)
        t_exit = time.time()
        rc = proc.wait()
        so.close()
        se.close()
        res["rc"] = rc
        res["wall_s"] = round(t_exit - t0, 1)
        if spec.event == "kill_companion":
            res["rc_note"] = "SIGKILL by the harness"
        # after the flight: the vehicle must end disarmed
        post_wait = 60.0 if spec.event in ("kill_companion",) else 45.0
        t_disarm = None
        res["_origin"] = self.rec.origin
        if self.sitl.alive():
            t_end = time.time() + post_wait
            while time.time() < t_end:
                if self.rec.last_hb > t_exit and not self.rec.armed:
                    t_disarm = time.time()
                    break
                time.sleep(0.1)
            if self.rec.armed:
                res["notes"].append(f"still armed ({self.rec.mode}) {post_wait:.0f} s after swarmsign exited: the harness landed it")
                self.rec.land()
                t_end = time.time() + 60
                while time.time() < t_end and self.rec.armed:
                    time.sleep(0.2)
                if self.rec.armed:
                    res["notes"].append("still armed 60 s after the harness's land command")
            time.sleep(1.5)
        seg = self.rec.end()
        res["event"] = ev
        res["control_since"] = control_since
        res["t0"], res["t_exit"], res["t_disarmed"] = t0, t_exit, t_disarm
        res["modes"] = [(round(t - t0, 2), m, a) for t, m, a in seg.modes]
        res["statustext"] = [(round(t - t0, 2), s, txt) for t, s, txt in seg.statustext]
        res["armed_ever"] = any(a for _, _, a in seg.modes)
        res["stdout"] = (fdir / "swarmsign.stdout").read_text(errors="replace")
        res["stderr"] = (fdir / "swarmsign.stderr").read_text(errors="replace")
        for ln in res["stdout"].splitlines():
            m = re.match(r"\s+(outcome|end)\s+(.*)", ln)
            if m:
                res["notes"].append(f"swarmsign {m.group(1)}: {m.group(2).strip()}")
        for ln in res["stderr"].splitlines():
            if re.search(r"ERROR|error:", ln):
                res["notes"].append("swarmsign stderr: " + re.sub(r"\x1b\[[0-9;]*m", "", ln).strip()[:240])
        ulog = None
        if self.fw == "px4":
            boot_t = self.sitl.t_start
            self.sitl.stop()  # closes this boot's ULog
            new = sorted((p for p in self.sitl.ulog_dir().glob("**/*.ulg") if p.stat().st_mtime >= boot_t - 2),
                         key=lambda p: p.stat().st_mtime)
            ulog = new[-1] if new else None
            res["ulog"] = str(ulog) if ulog else None
        res.update(analyse(self.fw, spec, res, seg, fdir, ulog, self.rec.truth_ref if spec.estimate == "vision" else None))
        res["_origin"] = list(res["_origin"]) if res.get("_origin") else None
        res["origin"] = res.pop("_origin")
        judge(self.fw, spec, res)
        log(f"    {spec.key}: rc {rc}, {res['verdict']}: {res['outcome']}")
        if spec.restart_after and self.sitl.alive():
            self.sitl.stop()
        # drop the bulky text from the summary row; it is in the flight folder
        return res

    def run(self, specs: list[FlightSpec]) -> None:
        groups: dict[str, list[FlightSpec]] = {}
        for s in specs:
            groups.setdefault(s.estimate, []).append(s)
        order = ["gnss", "vision"] if self.fw == "ardupilot" else ["vision", "gnss"]
        try:
            for est in order:
                if est not in groups:
                    continue
                self.session(est)
                for spec in groups[est]:
                    try:
                        self.results.append(self.fly(spec))
                    except Exception as exc:  # a harness failure: record it, go on
                        import traceback
                        log(f"harness error in {spec.key}: {exc}")
                        self.results.append({"flight": spec.name, "estimate": spec.estimate, "key": spec.key,
                                             "firmware": self.fw, "expected": spec.expected, "rc": None,
                                             "verdict": "ERROR", "outcome": f"harness error: {exc}",
                                             "notes": [traceback.format_exc()]})
                        self.sitl.stop()
                self.sitl.stop()
        finally:
            self.sitl.stop()
            self.rec.stop_flag = True


# ---------------------------------------------------------------------------------------------
# analysis


def read_tlog_setpoints(path: Path) -> list[tuple[float, float, float, float]]:
    out = []
    if not path.exists():
        return out
    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    while True:
        msg = m.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")
        if msg is None:
            break
        if msg.type_mask & 0x7:
            continue  # position ignored
        out.append((msg._timestamp, msg.x, msg.y, msg.z))
    return out


def read_csv_errors(path: Path) -> list[float]:
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    if not lines:
        return []
    hdr = lines[0].split(",")
    if "error_m" not in hdr:
        return []
    i = hdr.index("error_m")
    out = []
    for ln in lines[1:]:
        parts = ln.split(",")
        try:
            out.append(float(parts[i]))
        except (ValueError, IndexError):
            pass
    return out


def control_windows(modes: list[tuple[float, str, bool]], t_end: float) -> list[tuple[float, float]]:
    """Intervals (wall clock) in which the vehicle was armed and in GUIDED / OFFBOARD."""
    wins = []
    start = None
    for t, m, a in modes:
        on = a and m in ("GUIDED", "OFFBOARD")
        if on and start is None:
            start = t
        elif not on and start is not None:
            wins.append((start, t))
            start = None
    if start is not None:
        wins.append((start, t_end))
    return wins


def px4_truth_from_ulog(ulog: Path, seg: Segment, frame_ref, est: str) -> tuple[np.ndarray | None, dict]:
    """vehicle_local_position_groundtruth in the estimate's local frame, on the wall clock."""
    from pyulog import ULog
    info: dict = {}
    u = ULog(str(ulog), ["vehicle_local_position_groundtruth", "vehicle_local_position"])
    d = {x.name: x.data for x in u.data_list}
    if "vehicle_local_position_groundtruth" not in d:
        info["error"] = "no vehicle_local_position_groundtruth in the ULog"
        return None, info
    g = d["vehicle_local_position_groundtruth"]
    gref = (float(g["ref_lat"][-1]), float(g["ref_lon"][-1]), float(g["ref_alt"][-1]))
    if est == "vision":
        ref = frame_ref  # the feeder's frame = the EKF's local frame on vision
        info["frame"] = "feeder (vision) frame"
    else:
        e = d.get("vehicle_local_position")
        ref = (float(e["ref_lat"][-1]), float(e["ref_lon"][-1]), float(e["ref_alt"][-1])) if e is not None else None
        info["frame"] = "EKF origin (vehicle_local_position ref)"
    if ref is None:
        info["error"] = "no reference for the estimate frame"
        return None, info
    on, oe, od = ned_of(*gref, ref)
    info["gt_ref"], info["est_ref"], info["offset_ned"] = gref, ref, (on, oe, od)
    # boot clock -> wall clock, from the recorder's (receive time, time_boot) pairs
    if len(seg.boot) < 10:
        info["error"] = "too few time_boot samples to map the ULog clock"
        return None, info
    b = np.array(seg.boot)
    A = np.vstack([b[:, 1], np.ones(len(b))]).T
    k, c = np.linalg.lstsq(A, b[:, 0], rcond=None)[0]
    resid = b[:, 0] - (k * b[:, 1] + c)
    c += np.percentile(resid, 2)  # receive = send + transport; the earliest arrivals are the truest
    info["clock_rate"] = float(k)
    ts = g["timestamp"] * 1e-6
    tw = k * ts + c
    arr = np.column_stack([tw, g["x"] + on, g["y"] + oe, g["z"] + od])
    return arr, info


# How far the ULog's boot clock may run from the wall clock for its truth to be mapped by one line:
# PX4 SIH ran 1-3 % slow in SITL here; session 19 saw fits of 1.26 and 1.33 that put the truth
# 0.4-0.6 m off the estimate while the recorder's own truth was 0.13-0.15 m off the setpoints.
CLOCK_RATE_TOLERANCE = 0.05


def ulog_clock_maps(rate: float | None) -> bool:
    """Whether a ULog's boot clock, fitted onto the wall clock with this slope, can be trusted."""
    return rate is not None and abs(rate - 1.0) <= CLOCK_RATE_TOLERANCE


def llh_to_ned(rows, ref) -> np.ndarray:
    return np.array([(t, *ned_of(la, lo, al, ref)) for t, la, lo, al in rows])


def shift_rms(sp: np.ndarray, truth: np.ndarray) -> dict:
    """3D error between the setpoints and truth at the same time; the best time shift."""
    out = {}
    ts = sp[:, 0]
    inside = (ts > truth[0, 0] + 1.0) & (ts < truth[-1, 0] - 1.0)
    if inside.sum() < 20:
        return {"error": f"only {int(inside.sum())} setpoints overlap the truth"}
    sp = sp[inside]
    ts = sp[:, 0]

    def err_at(shift):
        tr = np.column_stack([np.interp(ts + shift, truth[:, 0], truth[:, i]) for i in (1, 2, 3)])
        return np.linalg.norm(tr - sp[:, 1:4], axis=1)

    e0 = err_at(0.0)
    out["n_setpoints"] = int(len(sp))
    out["rms_truth_m"] = float(np.sqrt(np.mean(e0 ** 2)))
    out["max_truth_m"] = float(e0.max())
    best = None
    for s in np.arange(-1.0, 1.0001, 0.01):
        r = float(np.sqrt(np.mean(err_at(s) ** 2)))
        if best is None or r < best[1]:
            best = (float(round(s, 2)), r)
    out["lag_s"], out["rms_best_lag_m"] = best
    tr = np.column_stack([np.interp(ts + best[0], truth[:, 0], truth[:, i]) for i in (1, 2, 3)])
    out["mean_offset_at_lag_m"] = [float(v) for v in (tr - sp[:, 1:4]).mean(axis=0)]
    return out


def analyse(fw: str, spec: FlightSpec, res: dict, seg: Segment, fdir: Path, ulog: Path | None, vision_ref) -> dict:
    out: dict = {"tracking": {}}
    tr = out["tracking"]
    errs = read_csv_errors(fdir / "log" / "flight.csv")
    if errs:
        e = np.array(errs)
        tr["csv_rows"] = len(errs)
        tr["rms_est_m"] = float(np.sqrt(np.mean(e ** 2)))
        tr["max_est_m"] = float(e.max())
    sps = read_tlog_setpoints(fdir / "log" / "flight.tlog")
    tr["setpoints_total"] = len(sps)
    if not sps:
        return out
    sp = np.array(sps)
    t_end = res["t_exit"] + 5
    wins = control_windows(seg.modes, t_end)
    keep = np.zeros(len(sp), bool)
    for a, b in wins:
        keep |= (sp[:, 0] >= a) & (sp[:, 0] <= b)
    tr["setpoints_in_control"] = int(keep.sum())
    tr["first_setpoint_rel_s"] = round(float(sp[0, 0] - res["t0"]), 2)
    tr["last_setpoint_rel_s"] = round(float(sp[-1, 0] - res["t0"]), 2)
    out["last_setpoint_t"] = float(sp[-1, 0])
    spc = sp[keep]
    if len(spc) < 20:
        return out
    # ground truth in the estimate's local frame
    truth = None
    if fw == "ardupilot":
        ref = vision_ref if spec.estimate == "vision" else res.get("_origin")
        tr["truth_source"] = "SIM_STATE (recorder)"
        tr["truth_frame"] = ("feeder (vision) frame: SIM_STATE about its first sample" if spec.estimate == "vision"
                             else "SIM_STATE about the EKF origin (GPS_GLOBAL_ORIGIN)")
        tr["truth_ref"] = ref
        if len(seg.truth) > 20 and ref is not None:
            truth = llh_to_ned(seg.truth, ref)
    else:
        recorder = None
        if ulog is not None:
            truth, info = px4_truth_from_ulog(ulog, seg, vision_ref, spec.estimate)
            tr["ulog"] = info
            tr["truth_source"] = "ULog vehicle_local_position_groundtruth"
        # the recorder's HIL_STATE_QUATERNION as a cross-check (vision frame only)
        if spec.estimate == "vision" and len(seg.truth) > 20 and vision_ref is not None:
            recorder = llh_to_ned(seg.truth, vision_ref)
            tr["recorder_truth"] = shift_rms(spc, recorder)
        if truth is not None and recorder is not None and not ulog_clock_maps(tr["ulog"].get("clock_rate")):
            truth = recorder
            tr["truth_source"] = (f"HIL_STATE_QUATERNION (recorder): the ULog's boot clock ran "
                                  f"{tr['ulog']['clock_rate']:.3f} x the wall clock, not mapped")
    out["_truth"] = truth
    if len(seg.truth) > 20 and seg.modes:
        ref0 = seg.truth[0][1:]
        T = llh_to_ned(seg.truth, ref0)
        arm_t = next((t for t, m, a in seg.modes if a), None)
        if arm_t is not None:
            i = min(np.searchsorted(T[:, 0], arm_t), len(T) - 1)
            d = T[-1, 1:3] - T[i, 1:3]
            out["landing_offset_m"] = float(np.hypot(*d))
    if truth is not None and len(truth) > 20:
        tr.update(shift_rms(spc, truth))
        # the estimate against truth (a check of the frames)
        if len(seg.lpos) > 20:
            lp = np.array(seg.lpos)
            m = (lp[:, 0] > truth[0, 0]) & (lp[:, 0] < truth[-1, 0])
            in_c = np.zeros(len(lp), bool)
            for a, b in wins:
                in_c |= (lp[:, 0] >= a) & (lp[:, 0] <= b)
            m &= in_c
            if m.sum() > 10:
                # LOCAL_POSITION_NED arrives ~ at once; compare with truth at receive time
                tt = np.column_stack([np.interp(lp[m, 0], truth[:, 0], truth[:, i]) for i in (1, 2, 3)])
                d = np.linalg.norm(tt - lp[m, 1:4], axis=1)
                tr["est_vs_truth_rms_m"] = float(np.sqrt(np.mean(d ** 2)))
    return out


def judge(fw: str, spec: FlightSpec, res: dict) -> None:
    rc = res["rc"]
    modes = res["modes"]
    ev = res.get("event", {})
    text = res.get("stdout", "") + res.get("stderr", "")
    notes = res["notes"]
    res.pop("_truth", None)
    landed = res.get("t_disarmed") is not None
    ok = False
    if spec.kind == "fence":
        m = re.search(r"by (?:up to )?([0-9.]+) m", text)
        by = float(m.group(1)) if m else None
        ok = rc == 2 and not res["armed_ever"] and by is not None and by > 0
        res["outcome"] = (f"exit {rc}; armed: {res['armed_ever']}; fence message: "
                          + (f"by {by:.3f} m" if by is not None else "no distance found"))
    elif spec.event == "takeover":
        t_cmd = ev.get("t_command")
        t_seen = next((t + res["t0"] for t, m, a in modes if t_cmd and t + res["t0"] > t_cmd and m == ev.get("mode")), None)
        t_last = res.get("last_setpoint_t")
        back = False
        if t_seen:
            back = any(m in ("GUIDED", "OFFBOARD") and t + res["t0"] > t_seen for t, m, a in modes)
        ev["t_mode_seen"] = t_seen
        if t_cmd and t_last:
            ev["last_sp_after_command_s"] = round(t_last - t_cmd, 3)
        if t_seen and t_last:
            ev["last_sp_after_mode_seen_s"] = round(t_last - t_seen, 3)
        ev["switched_back"] = back
        ok = (rc == 2 and t_seen is not None and not back
              and ev.get("last_sp_after_mode_seen_s", 99) <= 0.5)
        res["outcome"] = (f"mode {ev.get('mode')} seen {((t_seen or 0) - (t_cmd or 0)):.2f} s after the command; "
                          f"last setpoint {ev.get('last_sp_after_mode_seen_s')} s after it was seen "
                          f"({ev.get('last_sp_after_command_s')} s after the command); switched back: {back}; exit {rc}")
    elif spec.event == "kill_autopilot":
        t_kill = ev.get("t_kill")
        delay = res["t_exit"] - t_kill if t_kill else None
        ev["exit_after_kill_s"] = round(delay, 2) if delay is not None else None
        said_hb = bool(re.search(r"heartbeat", text, re.I))
        ev["reports_heartbeat_gone"] = said_hb
        ok = t_kill is not None and rc not in (0, None) and delay is not None and delay <= 5.0 and said_hb
        if t_kill is None:
            res["outcome"] = "never reached the kill point"
        else:
            res["outcome"] = f"exit {rc} {delay:.2f} s after SIGKILL of the SITL; mentions heartbeat: {said_hb}"
    elif spec.event == "kill_companion":
        t_kill = ev.get("t_kill")
        if t_kill is None:
            res["outcome"] = f"never reached the kill point (exit {rc})"
        else:
            seq = [(round(t + res["t0"] - t_kill, 2), m, a) for t, m, a in modes if t + res["t0"] >= t_kill - 0.01]
            ev["modes_after_kill"] = seq
            t_dis = res.get("t_disarmed")
            ev["disarmed_after_kill_s"] = round(t_dis - t_kill, 1) if t_dis else None
            ok = t_dis is not None and t_dis - t_kill <= 60
            seqs = " -> ".join(f"{m}{'' if a else ' (disarmed)'} @{t:.1f}s" for t, m, a in seq)
            res["outcome"] = f"after SIGKILL: {seqs or 'no mode change'}; disarmed: {ev['disarmed_after_kill_s']} s"
    else:
        if spec.kind == "informational":
            ok = rc in (0, 2) and (landed or not res["armed_ever"])
            reason = ""
            for ln in text.splitlines():
                if re.search(r"refused|abort|error", ln, re.I):
                    reason = ln.strip()
                    break
            res["outcome"] = f"exit {rc}; {'disarmed' if landed else 'NOT disarmed'}" + (f"; {reason[:160]}" if reason else "")
        else:
            ok = rc == 0 and landed
            res["outcome"] = f"exit {rc}; {'landed and disarmed' if landed else 'NOT disarmed after the flight'}"
            if rc != 0:
                for ln in res.get("stdout", "").splitlines():
                    if ln.startswith("refused") or ln.startswith("preflight: position estimate"):
                        res["notes"].append(ln.strip()[:300])
    res["verdict"] = "PASS" if ok else "FAIL"
    if spec.kind == "informational":
        res["verdict"] = "INFO-" + res["verdict"]


# ---------------------------------------------------------------------------------------------
# table


def fmt(v, nd=3):
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def table(results: list[dict], fw_label: str) -> str:
    hdr = ["flight", "firmware", "estimate", "exit", "expected", "outcome", "verdict", "RMS vs estimate (m)",
           "RMS vs truth (m)", "max vs truth (m)", "lag (s)", "RMS at best lag (m)", "notes"]
    rows = ["| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    for r in results:
        tr = r.get("tracking", {})
        extra = []
        if tr.get("est_vs_truth_rms_m") is not None:
            extra.append(f"estimate vs truth {tr['est_vs_truth_rms_m']:.3f} m RMS")
        if r.get("landing_offset_m") is not None and r.get("armed_ever") and r.get("t_disarmed"):
            extra.append(f"came down {r['landing_offset_m']:.2f} m (horizontal) from where it armed")
        kept = [n.replace("\n", " ")[:200] for n in r.get("notes", [])
                if not n.startswith("Traceback") and not re.match(r"(outcome|tracking|estimate)\s{2,}", n)]
        notes = "; ".join(kept + extra)
        cells = [r["flight"], fw_label, r["estimate"], fmt(r.get("rc")), r["expected"], r.get("outcome", ""),
                 r.get("verdict", ""), fmt(tr.get("rms_est_m")), fmt(tr.get("rms_truth_m")), fmt(tr.get("max_truth_m")),
                 (fmt(tr.get("lag_s"), 2) + (" (search edge)" if tr.get("lag_s") is not None and abs(tr["lag_s"]) >= 0.995 else "")),
                 fmt(tr.get("rms_best_lag_m")), notes]
        rows.append("| " + " | ".join(str(c).replace("|", "/") for c in cells) + " |")
    return "\n".join(rows)


def write_md(path: Path, meta: dict, md_table: str) -> None:
    label = meta["firmware"]
    md = [f"# swarmsign acceptance on {label} SITL", "",
          f"Run {meta['date_utc']} UTC, {meta['wall_min']} min, swarmsign `{meta['swarmsign']}` "
          f"({meta['swarmsign_path']}, sha256 {meta.get('swarmsign_sha256', 'not recorded')[:16]}, repo HEAD {meta['repo_head']}), "
          f"`{' '.join(meta['argv'])}`.", "",
          "Load (1/5/15-min load average) at the start of each session: "
          + "; ".join(f"{s['estimate']}: {s['loadavg']}" for s in meta["sessions"]), "",
          md_table, "",
          f"Raw figures, mode sequences, STATUSTEXT and commands: `{path.with_suffix('.json').name}`. "
          f"Logs: `{meta['run_dir']}`.", ""]
    path.write_text("\n".join(md))


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("firmware", nargs="?", choices=["ardupilot", "px4"], help="which SITL to start and fly")
    ap.add_argument("--px4-build", default="/work/sitl/px4/build/px4_sitl_default",
                    help="PX4's build/px4_sitl_default folder (bin/px4, etc/, rootfs/) [%(default)s]")
    ap.add_argument("--ardupilot", default="/work/sitl/ardupilot",
                    help="the ArduPilot checkout with build/sitl/bin/arducopter [%(default)s]")
    ap.add_argument("--swarmsign", default=str(REPO / "target/release/swarmsign"),
                    help="the swarmsign binary [%(default)s]")
    ap.add_argument("--only", help="comma-separated flights to run: NAME (every estimate) or NAME@gnss / NAME@vision; "
                                   "see --list")
    ap.add_argument("--list", action="store_true", help="list the flights of this firmware and exit")
    ap.add_argument("--speedup", type=float, default=1.0, help="SITL speed-up (1 = real time) [%(default)s]")
    ap.add_argument("--run-dir", help="scratch folder for logs (default /tmp/swarmsign-sitl/FW-STAMP)")
    ap.add_argument("--out-dir", default=str(REPO / "docs/sitl"), help="where the table (.md) and figures (.json) go [%(default)s]")
    ap.add_argument("--label", help="firmware label for the output names, e.g. px4-v1.16 (default: from the firmware)")
    ap.add_argument("--vision-prime", type=float, default=30.0,
                    help="seconds the bridge runs alone (`swarmsign mocap`) after each vision boot, before the flight "
                         "(0: none; the flight's own bridge then starts the EKF's fusion) [%(default)s]")
    ap.add_argument("--prime-origin", help="LAT,LON,ALT the harness sets as the global origin (SET_GPS_GLOBAL_ORIGIN) "
                    "before each vision prime, or none. Default: PX4 47.397742,8.545594,0 (the origin swarmsign "
                    "itself would set; PX4 v1.16 refuses to arm for some seconds after an origin is set), ArduPilot none")
    ap.add_argument("--from-json", metavar="FILE", help="rebuild the markdown table from a results JSON and exit")
    ap.add_argument("--extra-params", action="append", metavar="FILE",
                    help="a further parameter file (swarmsign params format) applied and checked after the "
                         "repository's, in every session; repeatable (for tuning experiments)")
    ap.add_argument("--flight-timeout", type=float, default=240.0, help="seconds one flight may take [%(default)s]")
    ap.add_argument("--script", metavar="TOML",
                    help="also fly this flight script (flight 'script', e.g. --only script@gnss); it takes off to 1.4 m")
    ap.add_argument("--feed-velocity", action="store_true",
                    help="the ground-truth feeder sends the true velocity with each pose (\"v\"), as a mocap "
                         "that measures velocities does; PX4 fuses it with EKF2_EV_CTRL bit 2")
    args = ap.parse_args()

    if args.from_json:
        meta = json.loads(Path(args.from_json).read_text())
        md_table = table(meta["results"], meta["firmware"])
        print(md_table)
        write_md(Path(args.from_json).with_suffix(".md"), meta, md_table)
        return 0
    if not args.firmware:
        ap.error("say which firmware: ardupilot or px4")
    specs = flight_specs(args.firmware, args.script)
    if args.list:
        for s in specs:
            print(f"{s.key:28s} {' '.join(s.argv)}{' (+ --mocap-udp)' if s.estimate == 'vision' else ''}\n{'':28s} expected: {s.expected}")
        return 0
    specs = select(specs, args.only)
    if not Path(args.swarmsign).exists():
        sys.exit(f"swarmsign binary not found: {args.swarmsign} (build it with cargo build --release, or pass --swarmsign)")
    label = args.label or ("ardupilot-4.5.7" if args.firmware == "ardupilot" else "px4-v1.16")
    h = Harness(args)
    t0 = time.time()
    log(f"run dir {h.run_dir}; {uptime()}")
    try:
        h.run(specs)
    except KeyboardInterrupt:
        log("interrupted")
    finally:
        h.sitl.stop()
    md_table = table(h.results, label)
    print("\n" + md_table + "\n")
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ver = subprocess.run([h.swarmsign, "--version"], capture_output=True, text=True).stdout.strip()
    rev = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    import hashlib
    sha = hashlib.sha256(Path(h.swarmsign).read_bytes()).hexdigest()
    meta = {"firmware": label, "swarmsign": ver, "swarmsign_path": h.swarmsign, "swarmsign_sha256": sha, "repo_head": rev,
            "argv": sys.argv, "run_dir": str(h.run_dir), "wall_min": round((time.time() - t0) / 60, 1),
            "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t0)), "sessions": h.sessions,
            "results": h.results}
    (out_dir / f"{label}.json").write_text(json.dumps(meta, indent=1, default=str))
    write_md(out_dir / f"{label}.md", meta, md_table)
    log(f"wrote {out_dir / (label + '.md')} and .json")
    return 0 if all(r.get("verdict", "").endswith("PASS") for r in h.results) else 1


if __name__ == "__main__":
    sys.exit(main())
