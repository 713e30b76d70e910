"""Fresh training data every epoch (the paper's online generation pipeline), for train.py's
`online_config` option.

Epoch `cursor` (0, 1, ... over the whole run, resumes included) trains on a set generated with
seed `seed_base + cursor` from the dataset TOML, by the Rust binary:

    SWARMSIGN dataset --config WORK/epoch-C.toml --out WORK/epoch-C --quiet

A mix of configs (`online_config` a comma list, `online_shares` their shares of the samples)
generates every part each epoch, part j of n with seed `seed_base + n * cursor + j`, and trains on
them concatenated. The parts must see positions in the same box (walk bounds, kineme centres and
sizes, window): the model's position scaling is set once, from the first part.

`swarmsign dataset` has no flags for the seed or the sample count, so WORK/epoch-C.toml is a copy of
the TOML with `[dataset] seed` and `samples` replaced. The set is loaded into memory and its folder
deleted at once; while an epoch trains, the next one is generated (one set on disk at a time).

Under torchrun (`share` = (rank, world), distributed.py) each rank generates only its share of
every part, `--shard RANK/WORLD`: the copy also sets `shard_size` to ceil(samples / WORLD), so
that the part has one shard file per rank (the committed TOMLs' 10,000 would leave ranks without
any). Sample i depends only on the seed and i, so the shares together are the set one process
generates, whatever the shard size.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np

from paths import REPO
from swarmsign_data import Dataset, load_dataset

_SECTION = re.compile(r"^\s*\[([^\]]+)\]")
_KEY = re.compile(r"^(\s*)(seed|samples|shard_size)(\s*=)")


def default_binary() -> Path:
    """target/release/swarmsign if it is built, else target/debug/swarmsign."""
    release = REPO / "target" / "release" / "swarmsign"
    return release if release.exists() else REPO / "target" / "debug" / "swarmsign"


def with_seed_and_samples(text: str, seed: int, samples: int, shard_size: int | None = None) -> str:
    """A dataset TOML with `[dataset] seed` and `samples` replaced, and `shard_size` when given
    (replaced, or added under the table's header); every other line as written."""
    values = {"seed": seed, "samples": samples} | ({"shard_size": shard_size} if shard_size else {})
    lines, section, header_at = [], "", None
    for line in text.splitlines():
        header = _SECTION.match(line)
        section = header.group(1).strip() if header else section
        if header and section == "dataset":
            header_at = len(lines)
        key = _KEY.match(line) if section == "dataset" else None
        if key and key.group(2) in values:
            lines.append(f"{key.group(1)}{key.group(2)}{key.group(3)} {values.pop(key.group(2))}")
        else:
            lines.append(line)
    if "shard_size" in values and header_at is not None:
        lines.insert(header_at + 1, f"shard_size = {values['shard_size']}")
    out = "\n".join(lines) + "\n"
    got = tomllib.loads(out).get("dataset", {})
    if got.get("seed") != seed or got.get("samples") != samples or (shard_size and got.get("shard_size") != shard_size):
        raise ValueError("the dataset TOML needs `seed = ...` and `samples = ...` lines in its [dataset] table")
    return out


def command(binary: Path, config: Path, out: Path) -> list[str]:
    """The generator's command line (the tests replace it with a synthetic writer)."""
    if not binary.exists():
        raise FileNotFoundError(f"{binary}: no swarmsign binary (cargo build --release, or set swarmsign_bin)")
    return [str(binary), "dataset", "--config", str(config), "--out", str(out), "--quiet"]


def split_samples(samples: int, shares: list[float]) -> list[int]:
    """`samples` split by `shares` (rounded; the last part takes the remainder)."""
    total = sum(shares)
    counts = [int(round(samples * w / total)) for w in shares[:-1]]
    return counts + [samples - sum(counts)]


def position_frame(config: dict) -> dict:
    """What fixes a set's position scaling: the window, the walk box, the kineme centres and sizes
    (the dataset TOML as parsed, keys absent taking the generator's defaults alike)."""
    walk, kin, smp = config.get("walk", {}), config.get("kineme", {}), config.get("sampling", {})
    return {"walk": {k: walk.get(k) for k in ("bounds_x_m", "bounds_y_m", "bounds_z_m")},
            "kineme": {k: kin.get(k) for k in ("centre_x_m", "centre_y_m", "centre_z_m", "size_m")},
            "sampling": {k: smp.get(k) for k in ("rate_hz", "window_s")}}


def concatenate(parts: list[Dataset]) -> Dataset:
    """The parts' samples one after the other (training shuffles them); the first part's metadata."""
    if len(parts) == 1:
        return parts[0]
    if len({p.window for p in parts}) > 1:
        raise ValueError(f"online parts with different windows: {[p.window for p in parts]}")
    columns = [f.name for f in fields(Dataset) if f.name != "metadata"]
    return Dataset(**{c: np.concatenate([getattr(p, c) for p in parts]) for c in columns},
                   metadata=parts[0].metadata)


class OnlineData:
    """Generates, loads and deletes one training set per epoch under `work`, one epoch ahead; with
    `share` (rank, world), only that rank's share of each part (`owned`: which samples of the set)."""

    def __init__(self, config: str | Path, samples: int, seed_base: int, binary: str | Path, work: Path,
                 shares: tuple[float, ...] = (), share: tuple[int, int] | None = None):
        if samples <= 0:
            raise ValueError("online data needs online_samples > 0 (samples per epoch)")
        paths = [Path(p.strip()) for p in str(config).split(",") if p.strip()]
        shares = [float(w) for w in shares] or [1.0] * len(paths)
        if len(shares) != len(paths) or min(shares) <= 0:
            raise ValueError(f"online_shares needs one positive share per online_config part: "
                             f"{len(paths)} parts, shares {shares}")
        self.templates = [p.read_text() for p in paths]
        frames = [position_frame(tomllib.loads(t)) for t in self.templates]
        if any(f != frames[0] for f in frames):
            raise ValueError(f"online parts must share the position box (walk bounds, kineme centres and "
                             f"sizes, window): {frames}")
        self.counts = split_samples(samples, shares)
        if min(self.counts) <= 0:
            raise ValueError(f"online_samples {samples} leaves a part empty: {self.counts}")
        self.samples = samples
        self.share = share
        if share:
            rank, world = share
            self.shard_sizes = [math.ceil(c / world) for c in self.counts]
            # this rank's shard file of part j holds samples [rank * size, (rank + 1) * size) of it
            offsets = np.cumsum([0] + self.counts[:-1])
            self.owned = np.concatenate([o + np.arange(rank * s, min(c, (rank + 1) * s))
                                         for o, s, c in zip(offsets, self.shard_sizes, self.counts)])
            if not len(self.owned):
                raise ValueError(f"online_samples {samples} leaves rank {rank} of {world} no sample")
        self.seed_base = seed_base
        self.binary = Path(binary) if str(binary) else default_binary()
        self.work = work
        shutil.rmtree(work, ignore_errors=True)  # a stopped run's half-written prefetch
        work.mkdir(parents=True)
        self.pending: tuple[int, list[subprocess.Popen]] | None = None

    def seed(self, cursor: int, part: int = 0) -> int:
        return self.seed_base + len(self.templates) * cursor + part

    def _files(self, cursor: int, part: int) -> tuple[Path, Path, Path]:
        stem = self.work / (f"epoch-{cursor}" if len(self.templates) == 1 else f"epoch-{cursor}-part-{part}")
        return stem.with_suffix(".toml"), stem, stem.with_suffix(".log")

    def _start(self, cursor: int) -> None:
        procs = []
        for j, (template, count) in enumerate(zip(self.templates, self.counts)):
            toml, out, log = self._files(cursor, j)
            shard = ["--shard", f"{self.share[0]}/{self.share[1]}"] if self.share else []
            toml.write_text(with_seed_and_samples(template, self.seed(cursor, j), count,
                                                  self.shard_sizes[j] if self.share else None))
            with log.open("w") as f:  # a file, not a pipe: nobody reads the output while training runs
                procs.append(subprocess.Popen(command(self.binary, toml, out) + shard, stdout=f,
                                              stderr=subprocess.STDOUT))
        self.pending = (cursor, procs)

    def _discard(self, cursor: int) -> None:
        for j in range(len(self.templates)):
            toml, out, log = self._files(cursor, j)
            shutil.rmtree(out, ignore_errors=True)
            toml.unlink(missing_ok=True)
            log.unlink(missing_ok=True)

    def _cancel(self) -> None:
        if self.pending:
            cursor, procs = self.pending
            for proc in procs:
                proc.kill()
                proc.wait()
            self._discard(cursor)
            self.pending = None

    def take(self, cursor: int, prefetch: bool) -> Dataset:
        """Epoch `cursor`'s set (waiting for its generation); then, with `prefetch`, starts the next."""
        if self.pending is None or self.pending[0] != cursor:
            self._cancel()
            self._start(cursor)
        _, procs = self.pending
        codes = [proc.wait() for proc in procs]
        self.pending = None
        parts = []
        for j, code in enumerate(codes):
            _, out, log = self._files(cursor, j)
            if code:
                failure = f"online data generation failed (exit {code}): {log.read_text()[-2000:]}"
                self._discard(cursor)
                raise RuntimeError(failure)
            if not self.share:
                parts.append(load_dataset(out))  # reads the arrays into memory, so the folder can go
            elif self.share[0] * self.shard_sizes[j] < self.counts[j]:  # else this rank holds none of the part
                parts.append(load_dataset(out, shards=[self.share[0]]))
        self._discard(cursor)
        if prefetch:
            self._start(cursor + 1)
        return concatenate(parts)

    def close(self) -> None:
        """Stops a generation still running and removes the work folder."""
        self._cancel()
        shutil.rmtree(self.work, ignore_errors=True)
