"""Fresh training data every epoch (the paper's online generation pipeline), for train.py's
`online_config` option.

Epoch `cursor` (0, 1, ... over the whole run, resumes included) trains on a set generated with
seed `seed_base + cursor` from the dataset TOML, by the Rust binary:

    SWARMSIGN dataset --config WORK/epoch-C.toml --out WORK/epoch-C --quiet

`swarmsign dataset` has no flags for the seed or the sample count, so WORK/epoch-C.toml is a copy of
the TOML with `[dataset] seed` and `samples` replaced. The set is loaded into memory and its folder
deleted at once; while an epoch trains, the next one is generated (one set on disk at a time).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

from paths import REPO
from swarmsign_data import Dataset, load_dataset

_SECTION = re.compile(r"^\s*\[([^\]]+)\]")
_KEY = re.compile(r"^(\s*)(seed|samples)(\s*=)")


def default_binary() -> Path:
    """target/release/swarmsign if it is built, else target/debug/swarmsign."""
    release = REPO / "target" / "release" / "swarmsign"
    return release if release.exists() else REPO / "target" / "debug" / "swarmsign"


def with_seed_and_samples(text: str, seed: int, samples: int) -> str:
    """A dataset TOML with `[dataset] seed` and `samples` replaced; every other line as written."""
    values = {"seed": seed, "samples": samples}
    lines, section = [], ""
    for line in text.splitlines():
        header = _SECTION.match(line)
        section = header.group(1).strip() if header else section
        key = _KEY.match(line) if section == "dataset" else None
        lines.append(f"{key.group(1)}{key.group(2)}{key.group(3)} {values[key.group(2)]}" if key else line)
    out = "\n".join(lines) + "\n"
    got = tomllib.loads(out).get("dataset", {})
    if got.get("seed") != seed or got.get("samples") != samples:
        raise ValueError("the dataset TOML needs `seed = ...` and `samples = ...` lines in its [dataset] table")
    return out


def command(binary: Path, config: Path, out: Path) -> list[str]:
    """The generator's command line (the tests replace it with a synthetic writer)."""
    if not binary.exists():
        raise FileNotFoundError(f"{binary}: no swarmsign binary (cargo build --release, or set swarmsign_bin)")
    return [str(binary), "dataset", "--config", str(config), "--out", str(out), "--quiet"]


class OnlineData:
    """Generates, loads and deletes one training set per epoch under `work`, one epoch ahead."""

    def __init__(self, config: str | Path, samples: int, seed_base: int, binary: str | Path, work: Path):
        if samples <= 0:
            raise ValueError("online data needs online_samples > 0 (samples per epoch)")
        self.template = Path(config).read_text()
        self.samples, self.seed_base = samples, seed_base
        self.binary = Path(binary) if str(binary) else default_binary()
        self.work = work
        shutil.rmtree(work, ignore_errors=True)  # a stopped run's half-written prefetch
        work.mkdir(parents=True)
        self.pending: tuple[int, subprocess.Popen] | None = None

    def seed(self, cursor: int) -> int:
        return self.seed_base + cursor

    def _files(self, cursor: int) -> tuple[Path, Path, Path]:
        stem = self.work / f"epoch-{cursor}"
        return stem.with_suffix(".toml"), stem, stem.with_suffix(".log")

    def _start(self, cursor: int) -> None:
        toml, out, log = self._files(cursor)
        toml.write_text(with_seed_and_samples(self.template, self.seed(cursor), self.samples))
        with log.open("w") as f:  # a file, not a pipe: nobody reads the output while training runs
            proc = subprocess.Popen(command(self.binary, toml, out), stdout=f, stderr=subprocess.STDOUT)
        self.pending = (cursor, proc)

    def _discard(self, cursor: int) -> None:
        toml, out, log = self._files(cursor)
        shutil.rmtree(out, ignore_errors=True)
        toml.unlink(missing_ok=True)
        log.unlink(missing_ok=True)

    def _cancel(self) -> None:
        if self.pending:
            cursor, proc = self.pending
            proc.kill()
            proc.wait()
            self._discard(cursor)
            self.pending = None

    def take(self, cursor: int, prefetch: bool) -> Dataset:
        """Epoch `cursor`'s set (waiting for its generation); then, with `prefetch`, starts the next."""
        if self.pending is None or self.pending[0] != cursor:
            self._cancel()
            self._start(cursor)
        _, proc = self.pending
        code = proc.wait()
        self.pending = None
        _, out, log = self._files(cursor)
        if code:
            raise RuntimeError(f"online data generation failed (exit {code}): {log.read_text()[-2000:]}")
        ds = load_dataset(out)  # reads the arrays into memory, so the folder can go
        self._discard(cursor)
        if prefetch:
            self._start(cursor + 1)
        return ds

    def close(self) -> None:
        """Stops a generation still running and removes the work folder."""
        self._cancel()
        shutil.rmtree(self.work, ignore_errors=True)
