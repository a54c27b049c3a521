"""Scenarios are data: a TOML file per test case.

::

    name = "paper_f_step"
    description = "600 W, grid frequency 50 -> 52 Hz at 1.0 s"
    duration = 2.0          # [s]
    p_ref = 600.0           # initial active-power reference [W]
    enable_t = 0.0          # [s] the operator enable rises (optional; 0: enabled from the start)

    [grid]
    frequency = 50.0        # [Hz]
    amplitude = 310.2687    # [V, phase peak]

    [[event]]
    t = 1.0                 # [s]
    grid_frequency = 52.0   # exactly one event kind, see EVENT_KINDS and STRUCT_KINDS

    [[event]]
    t = 1.5
    grid_sag_pct = 50.0     # kinds that last take a duration [s]
    duration = 0.1

    [[event]]
    t = 1.8
    disable = true          # the operator enable falls (RUN ramps down: STOP, then READY)

    [plant]                 # optional: the plant's Lg and rg against the controller's
    lg_scale = 1.3
    rg_scale = 1.3

Built-in scenarios ship inside the package (``pll-codegen scenarios`` lists
them); ``--scenario`` takes a built-in name or a path.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from .config import ConfigError, read_toml

__all__ = ["Event", "Scenario", "EVENT_KINDS", "STRUCT_KINDS", "CHANNELS", "builtin_names", "load_scenario",
           "parse_scenario"]

#: channels a sensor fault can name (converter current, grid current, PCC voltage, DC-link voltage)
CHANNELS = ("ia", "ib", "ic", "iga", "igb", "igc", "va", "vb", "vc", "vdc")

#: numeric event kinds -> (unit, lower bound, upper bound, duration: "no" | "optional" | "required")
EVENT_KINDS: dict[str, tuple[str, float, float, str]] = {
    "p_ref": ("W", 0.0, 1e6, "no"),
    "grid_frequency": ("Hz", 1.0, 1000.0, "no"),
    "grid_amplitude": ("V", 1.0, 1e5, "no"),     # >= 1 V: the metrics divide by the final amplitude
    "grid_phase_jump": ("deg", -360.0, 360.0, "no"),
    "grid_sag_pct": ("%", 0.0, 100.0, "required"),
    "grid_swell_pct": ("%", 0.0, 100.0, "required"),
    "grid_frequency_ramp": ("Hz/s", -100.0, 100.0, "required"),
    "unbalance_pct": ("%", 0.0, 50.0, "no"),
    "pcc_short_ohm": ("ohm", 0.0, 1e6, "optional"),
    "adc_noise_lsb": ("LSB rms", 0.0, 100.0, "no"),
    "vdc_v": ("V", 0.0, 2000.0, "no"),           # the DC source steps to it (> 0; converter.vdc_v's bound)
}
#: numeric kinds whose lower bound is excluded
_LO_OPEN = ("grid_amplitude", "grid_sag_pct", "grid_swell_pct", "pcc_short_ohm", "vdc_v")
#: event kinds with structured values
STRUCT_KINDS = {
    "harmonics": "array of [order, % of the fundamental] pairs, e.g. [[5, 5.0], [7, 5.0]]",
    "sensor_offset": "table {channel, value}: DC offset added to the channel [V or A]",
    "sensor_gain_pct": "table {channel, value}: gain error of the channel [%]",
    "sensor_stuck": "channel name: the code freezes at its present value",
    "sensor_saturate": "channel name: the reading sits at the upper rail",
    "reset": "true: the fault acknowledge with the enable released in its period (a held enable then "
             "starts the converter again: acknowledge and restart)",
    "ack": "true: the fault acknowledge alone (FAULT -> READY once the fault is gone; clears a latched trip; "
           "with the enable held, READY until a disable and an enable)",
    "enable": "true: the operator enable rises (a level, held until a disable)",
    "disable": "true: the operator enable falls (RUN ramps the current down: STOP, then READY)",
    "mcu_reset": "true: the MCU reboots (cold start, READY; a fault it had recorded latches: FAULT)",
}
#: the structured kinds whose only value is true (instantaneous)
_TRUE_KINDS = ("reset", "ack", "enable", "disable", "mcu_reset")
_STRUCT_DURATION = {"sensor_offset": "optional", "sensor_gain_pct": "optional", "sensor_stuck": "optional",
                    "sensor_saturate": "optional", "harmonics": "no", **{k: "no" for k in _TRUE_KINDS}}


@dataclass(frozen=True)
class Event:
    """One scenario event at time ``t`` [s] (``duration`` [s] for the kinds that last)."""
    t: float
    kind: str
    value: Any
    duration: float | None = None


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
    #: plant parameters against the controller's: multipliers of the configured Lg and rg
    lg_scale: float = 1.0
    rg_scale: float = 1.0
    #: time the operator enable rises [s] (0: from the start)
    enable_t: float = 0.0
    #: the plant's L, C and DC source against the configuration's (multipliers)
    l_scale: float = 1.0
    c_scale: float = 1.0
    vdc_scale: float = 1.0
    #: static sensor errors from t = 0: ((channel, gain error %), ...), ((channel, offset LSB), ...)
    sensor_gain_pct: tuple = ()
    sensor_offset_lsb: tuple = ()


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
    known = {"name", "description", "duration", "p_ref", "grid", "event", "plant", "enable_t", "sensors"}
    for key in data:
        if key not in known:
            near = difflib.get_close_matches(str(key), sorted(known), n=1)
            raise ConfigError(key, data[key], (f"unknown field (did you mean {near[0]}?)" if near else
                                               "unknown field (expected one of " + ", ".join(sorted(known)) + ")"))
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
    p_ref = _num("p_ref", data["p_ref"], *EVENT_KINDS["p_ref"][1:3], "W")
    # enable_t = duration: never enabled within the run
    enable_t = _num("enable_t", data.get("enable_t", 0.0), 0.0, duration, "s")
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
    amp = _num("grid.amplitude", grid["amplitude"], 1.0, 1e5, "V")   # >= 1 V, as grid_amplitude
    scales = {"lg_scale": "Lg", "rg_scale": "rg", "l_scale": "L", "c_scale": "C", "vdc_scale": "the DC source (converter.vdc_v)"}
    sc = {k: 1.0 for k in scales}
    if "plant" in data:
        pl = data["plant"]
        if not isinstance(pl, dict):
            raise ConfigError("plant", pl, "must be a table with " + ", ".join(scales))
        for key in pl:
            if key not in scales:
                raise ConfigError(f"plant.{key}", pl[key], "unknown field (expected " + ", ".join(scales) + ")")
        for key, what in scales.items():
            lo, hi = (0.5, 1.5) if key == "vdc_scale" else (0.1, 10.0)   # bounds: vdc beyond +-50 % trips
            sc[key] = _num(f"plant.{key}", pl.get(key, 1.0), lo, hi, f"x {what} of the config")
    lg_scale, rg_scale = sc["lg_scale"], sc["rg_scale"]
    gains, offsets = [], []
    if "sensors" in data:
        sn = data["sensors"]
        if not isinstance(sn, dict):
            raise ConfigError("sensors", sn, "must be a table with gain_pct and offset_lsb tables")
        for key in sn:
            if key not in ("gain_pct", "offset_lsb"):
                raise ConfigError(f"sensors.{key}", sn[key], "unknown field (expected gain_pct, offset_lsb)")
        for key, out, lim, unit in (("gain_pct", gains, 50.0, "%"), ("offset_lsb", offsets, 2048.0, "LSB")):
            tab = sn.get(key, {})
            if not isinstance(tab, dict):
                raise ConfigError(f"sensors.{key}", tab, "must be a table: channel = value")
            for ch, v in tab.items():
                _channel(f"sensors.{key}.{ch}", ch)
                out.append((ch, _num(f"sensors.{key}.{ch}", v, -lim, lim, unit)))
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
        kinds = [k for k in ev if k not in ("t", "duration")]
        for k in kinds:
            if k not in EVENT_KINDS and k not in STRUCT_KINDS:
                raise ConfigError(f"{where}.{k}", ev[k], "unknown event kind (expected one of "
                                  + ", ".join([*EVENT_KINDS, *STRUCT_KINDS]) + ")")
        if len(kinds) != 1:
            raise ConfigError(where, ev, "must have t and exactly one of "
                              + ", ".join([*EVENT_KINDS, *STRUCT_KINDS]))
        kind = kinds[0]
        if kind in EVENT_KINDS:
            unit, lo, hi, dur_rule = EVENT_KINDS[kind]
            value = _num(f"{where}.{kind}", ev[kind], lo, hi, unit, lo_open=kind in _LO_OPEN)
        else:
            dur_rule = _STRUCT_DURATION[kind]
            value = _struct_value(f"{where}.{kind}", kind, ev[kind])
        dur = None
        if "duration" in ev:
            if dur_rule == "no":
                raise ConfigError(f"{where}.duration", ev["duration"], f"{kind} takes no duration")
            dur = _num(f"{where}.duration", ev["duration"], 0.0, duration, "s", lo_open=True)
        elif dur_rule == "required":
            raise ConfigError(f"{where}.duration", None, f"missing: {kind} needs a duration [s]")
        events.append(Event(t=t, kind=kind, value=value, duration=dur))
    return Scenario(name=name, duration=duration, p_ref=p_ref, grid_frequency=f,
                    grid_amplitude=amp, events=tuple(events), description=desc, source=source,
                    lg_scale=lg_scale, rg_scale=rg_scale, enable_t=enable_t, l_scale=sc["l_scale"],
                    c_scale=sc["c_scale"], vdc_scale=sc["vdc_scale"], sensor_gain_pct=tuple(gains),
                    sensor_offset_lsb=tuple(offsets))


def _channel(field: str, value: Any) -> str:
    if value not in CHANNELS:
        raise ConfigError(field, value, "must be one of " + ", ".join(CHANNELS))
    return value


def _struct_value(field: str, kind: str, value: Any):
    if kind in _TRUE_KINDS:
        if value is not True:
            raise ConfigError(field, value, "must be true")
        return True
    if kind in ("sensor_stuck", "sensor_saturate"):
        return _channel(field, value)
    if kind in ("sensor_offset", "sensor_gain_pct"):
        if not isinstance(value, dict) or set(value) != {"channel", "value"}:
            raise ConfigError(field, value, "must be a table { channel = \"va\", value = 1.0 }")
        ch = _channel(f"{field}.channel", value["channel"])
        unit = "%" if kind == "sensor_gain_pct" else ("V" if ch.startswith("v") else "A")
        lim = 50.0 if kind == "sensor_gain_pct" else 1e4
        return (ch, _num(f"{field}.value", value["value"], -lim, lim, unit))
    # harmonics
    if not isinstance(value, list) or not value:
        raise ConfigError(field, value, "must be a non-empty array of [order, pct] pairs")
    out = []
    for j, pair in enumerate(value):
        f = f"{field}[{j}]"
        if not isinstance(pair, list) or len(pair) != 2:
            raise ConfigError(f, pair, "must be [order, pct]")
        order, pct = pair
        if isinstance(order, bool) or not isinstance(order, int) or not 2 <= order <= 50:
            raise ConfigError(f"{f}.order", order, "must be an integer from 2 to 50")
        if order % 3 == 0:
            raise ConfigError(f"{f}.order", order, "a zero-sequence harmonic drives no current in a "
                              "three-wire system: not modelled")
        out.append((order, _num(f"{f}.pct", pct, 0.0, 50.0, "% of the fundamental")))
    return tuple(out)


def _builtin_dir():
    return resources.files("pll_codegen").joinpath("data/scenarios")


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    return sorted(p.name[:-5] for p in _builtin_dir().iterdir() if p.name.endswith(".toml"))


def scenario_data(name_or_path: str | Path, flag: str = "--scenario") -> tuple[dict, str]:
    """The TOML table of a built-in scenario (by name) or of a scenario file, and its source."""
    s = str(name_or_path)
    if s in builtin_names():
        text = _builtin_dir().joinpath(s + ".toml").read_text(encoding="utf-8")
        try:
            return tomllib.loads(text), f"<builtin {s}>"
        except tomllib.TOMLDecodeError as exc:             # pragma: no cover - the shipped files parse
            raise ConfigError(flag, s, f"TOML syntax error: {exc}") from None
    p = Path(s)
    if not p.is_file():
        near = difflib.get_close_matches(s, builtin_names(), n=1)
        raise ConfigError(flag, s, "neither a built-in scenario (" + ", ".join(builtin_names())
                          + ") nor a readable file" + (f"; did you mean {near[0]}?" if near else ""))
    # not UTF-8, a byte-order mark, too deep, bad syntax: config.read_toml says which
    return read_toml(p, flag), str(p)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario file by path."""
    return parse_scenario(*scenario_data(name_or_path))
