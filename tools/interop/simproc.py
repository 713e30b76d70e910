"""A `swarmsign sim` subprocess on a free loopback port, for the interoperability tests.

The binary is taken from $SWARMSIGN_BIN, else target/debug/swarmsign (built if missing).
"""

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def binary() -> str:
    env = os.environ.get("SWARMSIGN_BIN")
    if env:
        return env
    path = REPO / "target" / "debug" / "swarmsign"
    if not path.exists():
        subprocess.run(["cargo", "build", "--bin", "swarmsign"], cwd=REPO, check=True, timeout=1200)
    return str(path)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sim:
    """A `swarmsign sim` subprocess listening on udpin:127.0.0.1:port (the client speaks first)."""

    def __init__(self, tmp: Path, flavour: str, extra=(), duration_s: int = 60):
        self.port = free_udp_port()
        self.tlog = tmp / f"sim-{flavour}-{self.port}.tlog"
        self.proc = subprocess.Popen(
            [binary(), "sim", "--listen", f"udpin:127.0.0.1:{self.port}", "--flavour", flavour,
             "--tlog", str(self.tlog), "--duration", str(duration_s), *extra],
            stderr=subprocess.PIPE, text=True)
        time.sleep(0.3)
        assert self.proc.poll() is None, self.proc.stderr.read()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
