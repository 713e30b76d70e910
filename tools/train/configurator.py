"""Config overrides for train.py (nanoGPT's "poor man's configurator", as a function).

    python train.py config/default_cpu.py --batch_size=64 --features="('relpos','orient')"

Positional arguments are config files (Python, executed in order); `--key=value` arguments override
single keys. A key must already exist in the defaults, and a value must keep its type (an int is
accepted where a float is expected; a list where a tuple is). Values are Python literals; anything
that does not parse as one is taken as a string.
"""

from __future__ import annotations

import ast
from pathlib import Path


def _coerce(key: str, value, default):
    if default is None or isinstance(value, type(default)):
        return value
    if isinstance(default, bool) or isinstance(value, bool):
        raise TypeError(f"--{key}: expected {type(default).__name__}, got {value!r}")
    if isinstance(default, float) and isinstance(value, int):
        return float(value)
    if isinstance(default, tuple) and isinstance(value, list):
        return tuple(value)
    raise TypeError(f"--{key}: expected {type(default).__name__}, got {type(value).__name__} {value!r}")


def _parse(text: str):
    try:
        return ast.literal_eval(text)
    except (SyntaxError, ValueError):
        return text


def apply_file(path: str, config: dict) -> None:
    """Executes a config file and copies the names it sets that exist in `config`; an unknown name fails."""
    scope: dict = {}
    exec(compile(Path(path).read_text(), path, "exec"), scope)
    for key, value in scope.items():
        if key.startswith("_") or callable(value) or type(value).__name__ == "module":
            continue
        if key not in config:
            raise KeyError(f"{path}: unknown config key {key!r}")
        config[key] = _coerce(key, value, config[key])


def configure(config: dict, argv: list[str]) -> list[str]:
    """Applies config files and --key=value overrides from `argv` to `config` in place; returns the
    files applied, in order."""
    files = []
    for arg in argv:
        if not arg.startswith("--"):
            apply_file(arg, config)
            files.append(arg)
            continue
        if "=" not in arg:
            raise ValueError(f"{arg}: overrides are written --key=value")
        key, text = arg[2:].split("=", 1)
        if key not in config:
            raise KeyError(f"--{key}: unknown config key (known: {', '.join(sorted(config))})")
        value = _parse(text)
        if isinstance(config[key], str) and not isinstance(value, str):
            value = text  # a string key takes the text as written: --train_shards=9
        config[key] = _coerce(key, value, config[key])
    return files
