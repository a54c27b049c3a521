"""Scenarios are data: a TOML file per test case.

::

    name = "paper_f_step"
    description = "600 W, grid frequency 50 -> 52 Hz at 1.0 s"
    duration = 2.0          # [s]
    p_ref = 600.0           # initial active-power reference [W]

    [grid]
    frequency = 50.0        # [Hz]
    amplitude = 310.2687    # [V, phase peak]

    [[event]]
    t = 1.0                 # [s]
    grid_frequency = 52.0   # exactly one of: p_ref [W], grid_frequency [Hz],
                            # grid_amplitude [V], grid_phase_jump [deg]

Built-in scenarios ship inside the package (``pll-codegen scenarios`` lists
them); ``--scenario`` takes a built-in name or a path.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .config import ConfigError

__all__ = ["Event", "Scenario", "EVENT_KINDS", "builtin_names", "load_scenario", "parse_scenario"]

#: event kind -> (unit, lower bound, upper bound)
EVENT_KINDS: dict[str, tuple[str, float, float]] = {
    "p_ref": ("W", 0.0, 1e6),
    "grid_frequency": ("Hz", 1.0, 1000.0),
    "grid_amplitude": ("V", 0.0, 1e5),
    "grid_phase_jump": ("deg", -360.0, 360.0),
}


@dataclass(frozen=True)
class Event:
    """One scenario event at time ``t`` [s]."""
    t: float
    kind: str
    value: float


@dataclass(frozen=True)
class Scenario:
    """A closed-loop test case."""
    name: str
    duration: float
    p_ref: float
    grid_frequency: float
    grid_amplitude: float
    events: tuple[Event, ...]
    description: str = ""
    source: str = "<builtin>"


def _num(field: str, value: Any, lo: float, hi: float, unit: str, *, lo_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(field, value, f"must be a number [{unit}]")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(field, value, "must be finite")
    if (value <= lo if lo_open else value < lo) or value > hi:
        op = ">" if lo_open else ">="
        raise ConfigError(field, value, f"must be {op} {lo:g} and <= {hi:g} [{unit}]")
    return value


def parse_scenario(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a scenario mapping (as read from TOML).

    Raises
    ------
    ConfigError
        Naming the field (``event[2].t``), the value and the reason.
    """
    if not isinstance(data, dict):
        raise ConfigError("scenario", data, "must be a table")
    known = {"name", "description", "duration", "p_ref", "grid", "event"}
    for key in data:
        if key not in known:
            raise ConfigError(key, data[key], "unknown field (expected one of " + ", ".join(sorted(known)) + ")")
    for key in ("name", "duration", "p_ref", "grid"):
        if key not in data:
            raise ConfigError(key, None, "missing")
    name = data["name"]
    if not isinstance(name, str) or not name or not all(ch.isalnum() or ch in "_-." for ch in name):
        raise ConfigError("name", name, "must be a non-empty string of letters, digits, _ - .")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ConfigError("description", desc, "must be a string")
    duration = _num("duration", data["duration"], 0.0, 100.0, "s", lo_open=True)
    p_ref = _num("p_ref", data["p_ref"], *EVENT_KINDS["p_ref"][1:], "W")
    grid = data["grid"]
    if not isinstance(grid, dict):
        raise ConfigError("grid", grid, "must be a table with frequency and amplitude")
    for key in grid:
        if key not in ("frequency", "amplitude"):
            raise ConfigError(f"grid.{key}", grid[key], "unknown field (expected frequency, amplitude)")
    for key in ("frequency", "amplitude"):
        if key not in grid:
            raise ConfigError(f"grid.{key}", None, "missing")
    f = _num("grid.frequency", grid["frequency"], 1.0, 1000.0, "Hz")
    amp = _num("grid.amplitude", grid["amplitude"], 0.0, 1e5, "V", lo_open=True)
    raw_events = data.get("event", [])
    if not isinstance(raw_events, list):
        raise ConfigError("event", raw_events, "must be an array of tables ([[event]])")
    events = []
    last_t = 0.0
    for n, ev in enumerate(raw_events):
        where = f"event[{n}]"
        if not isinstance(ev, dict):
            raise ConfigError(where, ev, "must be a table")
        if "t" not in ev:
            raise ConfigError(f"{where}.t", None, "missing")
        t = _num(f"{where}.t", ev["t"], 0.0, duration, "s", lo_open=True)
        if t < last_t:
            raise ConfigError(f"{where}.t", t, f"events must be in time order (previous at {last_t:g} s)")
        last_t = t
        kinds = [k for k in ev if k != "t"]
        for k in kinds:
            if k not in EVENT_KINDS:
                raise ConfigError(f"{where}.{k}", ev[k], "unknown event kind (expected one of "
                                  + ", ".join(EVENT_KINDS) + ")")
        if len(kinds) != 1:
            raise ConfigError(where, ev, "must have t and exactly one of " + ", ".join(EVENT_KINDS))
        kind = kinds[0]
        unit, lo, hi = EVENT_KINDS[kind]
        value = _num(f"{where}.{kind}", ev[kind], lo, hi, unit, lo_open=(kind == "grid_amplitude"))
        events.append(Event(t=t, kind=kind, value=value))
    return Scenario(name=name, duration=duration, p_ref=p_ref, grid_frequency=f,
                    grid_amplitude=amp, events=tuple(events), description=desc, source=source)


def _builtin_dir():
    return resources.files("pll_codegen").joinpath("data/scenarios")


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    return sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario file by path."""
    s = str(name_or_path)
    if s in builtin_names():
        text = _builtin_dir().joinpath(s + ".toml").read_text(encoding="utf-8")
        source = f"<builtin {s}>"
    else:
        p = Path(s)
        if not p.is_file():
            raise ConfigError("--scenario", s, "neither a built-in scenario ("
                              + ", ".join(builtin_names()) + ") nor a readable file")
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError("--scenario", s, f"cannot read: {exc.strerror}") from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--scenario", s, f"TOML syntax error: {exc}") from None
    return parse_scenario(data, source)
