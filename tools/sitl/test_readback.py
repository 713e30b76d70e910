"""readback.py on a dry run: the flight's message steps are found in its log, each is observed
from its own receiver and decoded, and the readings are scored against what the steps said."""

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "interop"))
from simproc import REPO, binary  # noqa: E402


def test_a_dry_run_reads_back(tmp_path):
    log = tmp_path / "log"
    subprocess.run([binary(), "fly", "--dry-run", "configs/scripts/messages.toml", "--log-dir", str(log)],
                   cwd=REPO, check=True, capture_output=True, timeout=300)
    out = tmp_path / "readings.json"
    done = subprocess.run([sys.executable, str(HERE / "readback.py"), str(log), "--swarmsign", binary(),
                           "--json", str(out)], cwd=REPO, check=True, capture_output=True, text=True,
                          timeout=600)
    readings = json.loads(out.read_text())
    assert [(r["step"], r["word"], r["level"], r["direction"]) for r in readings] == [
        (2, "orbit", 2, "right"), (3, "alert", 1, "up")]
    assert abs(readings[0]["receiver"][0] + 4.0) < 0.05, readings[0]  # 4 m south, as the script says
    # the orbit reads back whole: its receiver looks at it from where the script put it
    assert readings[0]["read"] is not None and readings[0]["read"]["word"] == "orbit", readings[0]
    assert "2 messages: exact" in done.stdout, done.stdout
