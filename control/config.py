"""Load and validate TOML configuration files with units.

Every config value in this project is SI and documented with its unit. This module
turns a TOML table into typed values and, when something is wrong, raises a
``ConfigError`` that names the file, the key and the expected unit, e.g.::

    array.toml: [delta].link_length: expected a number in m (> 0), got 'abc'

``Field`` describes one key; ``read_section`` validates one table against a list of
fields. Other packages (fabric, hardware) reuse it for their own files.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any
from collections.abc import Sequence

__all__ = ["ConfigError", "Field", "read_section", "load_toml", "asset_path"]


class ConfigError(ValueError):
    """A configuration file is malformed: the message names the key and the unit."""


@dataclass(frozen=True)
class Field:
    """One expected key of a config table.

    kind: "float", "int", "bool", "str" or "floats" (a list of numbers).
    unit: printed in errors, e.g. "m", "rad", "s", "fraction", "count".
    low/high: inclusive bounds (None: unbounded); low_open/high_open make them strict.
    length: required list length for "floats".
    """

    name: str
    kind: str
    unit: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    default: Any = None
    required: bool = True
    length: int | None = None

    def describe(self) -> str:
        rng = []
        if self.low is not None:
            rng.append(("> " if self.low_open else ">= ") + f"{self.low:g}")
        if self.high is not None:
            rng.append(("< " if self.high_open else "<= ") + f"{self.high:g}")
        what = {
            "float": "a number",
            "int": "an integer",
            "bool": "true or false",
            "str": "a string",
            "floats": f"a list of {self.length or 'N'} numbers",
        }[self.kind]
        unit = f" in {self.unit}" if self.unit else ""
        bounds = f" ({', '.join(rng)})" if rng else ""
        return f"{what}{unit}{bounds}"


def _check_number(value: Any, field: Field) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    if not math.isfinite(float(value)):
        return False
    if field.low is not None:
        if value < field.low or (field.low_open and value == field.low):
            return False
    if field.high is not None:
        if value > field.high or (field.high_open and value == field.high):
            return False
    return True


def read_section(
    table: dict[str, Any], section: str, fields: Sequence[Field], *, source: str
) -> dict[str, Any]:
    """Validate ``table[section]`` against ``fields``; return {name: value}.

    Unknown keys are an error too (a typo must not silently fall back to a default).
    """
    raw = table.get(section)
    if raw is None:
        if all(not f.required for f in fields):
            raw = {}
        else:
            raise ConfigError(f"{source}: missing table [{section}]")
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: [{section}] must be a table")
    known = {f.name for f in fields}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ConfigError(
            f"{source}: [{section}] has unknown key(s) {', '.join(unknown)}; "
            f"expected some of {', '.join(sorted(known))}"
        )
    out: dict[str, Any] = {}
    for f in fields:
        where = f"{source}: [{section}].{f.name}"
        if f.name not in raw:
            if f.required:
                raise ConfigError(f"{where}: missing; expected {f.describe()}")
            out[f.name] = f.default
            continue
        value = raw[f.name]
        ok = True
        if f.kind == "float":
            ok = _check_number(value, f)
            value = float(value) if ok else value
        elif f.kind == "int":
            ok = isinstance(value, int) and not isinstance(value, bool) and _check_number(value, f)
        elif f.kind == "bool":
            ok = isinstance(value, bool)
        elif f.kind == "str":
            ok = isinstance(value, str)
        elif f.kind == "floats":
            ok = (
                isinstance(value, list)
                and (f.length is None or len(value) == f.length)
                and all(_check_number(v, f) for v in value)
            )
            value = [float(v) for v in value] if ok else value
        else:  # pragma: no cover - programming error
            raise ValueError(f"unknown field kind {f.kind!r}")
        if not ok:
            raise ConfigError(f"{where}: expected {f.describe()}, got {value!r}")
        out[f.name] = value
    return out


def load_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Read a TOML file; return (table, display name). Syntax errors become ConfigError."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh), path.name
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path.name}: not valid TOML: {exc}") from None


def asset_path(*parts: str) -> Path:
    """Path of a file shipped in the ``assets`` package (works from an installed copy)."""
    return Path(str(resources.files("assets").joinpath(*parts)))
