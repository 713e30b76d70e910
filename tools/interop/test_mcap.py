"""`listen --mcap` read by Foxglove's own Python MCAP libraries: the file's structure (mcap's reader),
and every protobuf message decoded with the descriptor set its schema carries
(mcap-protobuf-support), as Foxglove and Rerun decode them.

The binary is taken from $SWARMSIGN_BIN, else target/debug/swarmsign (built if missing).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from simproc import REPO, binary


def run(*args: str) -> str:
    out = subprocess.run([binary(), *args], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, f"{args}\n{out.stdout}\n{out.stderr}"
    return out.stdout


def test_a_recording_decodes_with_foxglove_readers(tmp_path: Path):
    # a short stream of one circle, filmed with tag 5, read from the frames and recorded
    run("plan", "--shape", "circle", "--size", "0.6", "--normal", "-1,0,0", "--duration", "8",
        "--csv", str(tmp_path / "circle.csv"))
    rows = [line.split(",") for line in (tmp_path / "circle.csv").read_text().splitlines()[1:]]
    with (tmp_path / "poses.csv").open("w") as f:
        f.write("t,x,y,z,qw,qx,qy,qz\n")
        # observer frame: x right (east), y down, z forward (north, 4 m ahead); the tag faces back
        hover = [["%.2f" % (-2.0 + k / 30), *rows[0][1:4]] for k in range(60)]
        for t, n, e, d in [r[:4] for r in hover + rows[::3]]:
            f.write(f"{float(t) + 2.0:.4f},{float(e):.5f},{float(d) + 1.25:.5f},{4 + float(n):.5f},"
                    "0.5,0.5,-0.5,0.5\n")
    run("camera", "render", "--poses", str(tmp_path / "poses.csv"), "--out", str(tmp_path / "frames"),
        "--tag-id", "5")
    run("listen", "--frames", str(tmp_path / "frames"), "--tract", "--mcap", str(tmp_path / "seen.mcap"),
        "--mcap-every", "10")

    with (tmp_path / "seen.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = {c.topic: summary.schemas[c.schema_id] for c in channels.values()}
        assert {t: (schemas[t].name, channels[t].message_encoding) for t in channels} == {
            "/camera/image": ("foxglove.CompressedImage", "protobuf"),
            "/camera/tags": ("foxglove.ImageAnnotations", "protobuf"),
            "/neighbours/5/pose": ("foxglove.PoseInFrame", "protobuf"),
        } | ({"/messages": ("swarmsign.Report", "json")} if "/messages" in channels else {})
        seen: dict[str, list] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            seen.setdefault(channel.topic, []).append((message.log_time, decoded))

    images, tags, poses = seen["/camera/image"], seen["/camera/tags"], seen["/neighbours/5/pose"]
    assert len(images) == len(tags) >= 20 and len(poses) >= 10 * len(images) - 10
    for log_time, im in images:
        assert im.format == "jpeg" and im.frame_id == "camera"
        assert im.data[:2] == b"\xff\xd8", "a JPEG"
        assert im.timestamp.seconds * 10**9 + im.timestamp.nanos == log_time
    for _, a in tags:
        assert [t.text for t in a.texts] == ["tag 5"]
        assert len(a.points) == 1 and len(a.points[0].points) == 4 and a.points[0].type == 2
    for _, p in poses:
        assert p.frame_id == "camera"
        assert 3.4 < p.pose.position.z < 4.7, p.pose.position
        q = p.pose.orientation
        assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1) < 1e-6
