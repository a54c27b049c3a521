"""The grid's operating envelope as points and scenarios (no runs).

The envelope (``[envelope]`` of the configuration, defaults from EN 50549-1) spans
the grid frequency, the grid amplitude, the grid strength (the Lg, rg the observer
is told: a grid-strength point is a configuration of its own, with its own range
analysis and its own generated C) and the active power. A point is a cold start
on such a grid, a start during a frequency ramp at the rate of change of frequency
the envelope withstands, or a trip (a PCC short) and an operator reset off nominal.

:func:`envelope_points` lays the grid of points out, :func:`point_config` and
:func:`point_scenario` give a point's configuration and closed-loop scenario, and
:func:`range_scenarios` the range analysis's share of them. These are facts of the
configuration, in the layer of the scenarios: the range analysis
(:mod:`pll_codegen.ranges`) needs them and must not depend on the application that
runs and judges the points (:mod:`pll_codegen.envelope`).
"""
from __future__ import annotations

import random
from dataclasses import dataclass

from .config import Config, ConfigError, with_overrides
from .scenario import Scenario, parse_scenario

__all__ = ["START_S", "T_SHORT", "T_RESET", "TRIP_S", "EnvelopePoint", "envelope_points", "point_config",
           "point_scenario", "range_scenarios"]

#: duration of a start point [s]: lock (<= 0.3 s), current ramp, settling, the final window
START_S = 0.6
#: the trip-and-reset point: short at T_SHORT for 50 ms, reset at T_RESET (after the LC ringing that
#: the short's end starts, which trips over-voltage for about 100 ms), end at TRIP_S [s]
T_SHORT, T_RESET, TRIP_S = 0.35, 0.6, 1.2

@dataclass(frozen=True)
class EnvelopePoint:
    """One point: a grid, a grid strength, a power and what happens."""
    kind: str               #: "start", "ramp" or "trip_reset"
    f_hz: float             #: grid frequency at the start [Hz]
    vg_pu: float            #: grid amplitude [pu of grid.vg_v]
    strength: float         #: Lg, rg of the configuration (observer and plant) times this
    p_w: float              #: active-power reference [W]
    rocof_hz_s: float = 0.0  #: frequency ramp over the whole run [Hz/s] (kind "ramp")

    @property
    def name(self) -> str:
        tag = f"_{self.rocof_hz_s:+g}Hzps" if self.kind == "ramp" else ""
        return (f"env_{self.kind}_{self.f_hz:g}Hz_{self.vg_pu:g}pu_x{self.strength:g}_{self.p_w:g}W{tag}"
                .replace("+", "p").replace("-", "m"))


def _axis(lo: float, hi: float, nominal: float, n: int) -> list[float]:
    """``n`` values from ``lo`` to ``hi`` (the nominal among them when ``n`` is odd)."""
    if n == 1:
        return [nominal]
    vals = [lo + (hi - lo) * j / (n - 1) for j in range(n)]
    if n % 2 == 1 and lo <= nominal <= hi:
        vals[n // 2] = nominal
    return [round(v, 6) for v in vals]


def envelope_points(cfg: Config, points: int = 3) -> list[EnvelopePoint]:
    """The grid of the envelope: ``points`` frequencies x ``points`` amplitudes x three
    grid strengths (min, 1, max) x two powers (min, rated), cold starts; plus starts
    during a frequency ramp (+ and - the envelope's ROCOF, nominal strength, rated
    power) and a trip and reset at the envelope's low corner."""
    if not isinstance(points, int) or isinstance(points, bool) or not 1 <= points <= 15:
        raise ConfigError("--points", points, "must be an integer from 1 to 15 (values per axis)")
    env, f0, p_rated = cfg.envelope, cfg.grid.f_hz, cfg.reference.p_ref_w
    freqs = _axis(env.f_min_pu * f0, env.f_max_pu * f0, f0, points)
    amps = _axis(env.vg_min_pu, env.vg_max_pu, 1.0, points)
    strengths = sorted({env.strength_min, 1.0, env.strength_max})
    powers = sorted({env.p_min_w, p_rated})
    out = [EnvelopePoint("start", f, a, s, p) for s in strengths for p in powers for a in amps for f in freqs]
    # a ramp that starts inside the envelope and stays inside it for the whole run
    span = env.rocof_hz_s * START_S
    if env.rocof_hz_s > 0:
        out.append(EnvelopePoint("ramp", round(max(env.f_min_pu * f0, f0 - span), 6), 1.0, 1.0, p_rated,
                                 env.rocof_hz_s))
        out.append(EnvelopePoint("ramp", round(min(env.f_max_pu * f0, f0 + span), 6), 1.0, 1.0, p_rated,
                                 -env.rocof_hz_s))
    out.append(EnvelopePoint("trip_reset", round(env.f_min_pu * f0, 6), env.vg_min_pu, 1.0, p_rated))
    return out


def point_config(cfg: Config, pt: EnvelopePoint) -> Config:
    """The configuration of a point's grid strength (the observer is told the grid it runs on)."""
    if pt.strength == 1.0:
        return cfg
    return with_overrides(cfg, plant={"lg_h": cfg.plant.lg_h * pt.strength,
                                      "rg_ohm": cfg.plant.rg_ohm * pt.strength})


def point_scenario(cfg: Config, pt: EnvelopePoint) -> Scenario:
    """The closed-loop scenario of a point."""
    events: list[dict] = []
    duration = START_S
    if pt.kind == "ramp":
        events.append({"t": 1e-4, "grid_frequency_ramp": pt.rocof_hz_s, "duration": START_S - 2e-4})
    elif pt.kind == "trip_reset":
        duration = TRIP_S
        events += [{"t": T_SHORT, "pcc_short_ohm": 1.0, "duration": 0.05}, {"t": T_RESET, "reset": True}]
    d = {"name": pt.name, "description": f"envelope point: {pt.kind}", "duration": duration, "p_ref": pt.p_w,
         "grid": {"frequency": pt.f_hz, "amplitude": pt.vg_pu * cfg.grid.vg_v}, "event": events}
    return parse_scenario(d, f"<envelope {pt.name}>")


def range_scenarios(cfg: Config, n_random: int = 3, seed: int = 1) -> list[Scenario]:
    """The envelope's share of the range analysis, at the configuration's own grid
    strength: the four frequency x amplitude corners at rated power, two at the lowest
    power, ``n_random`` random interior points, the two ramps, the trip and reset, and a
    start with a 2 V offset on a voltage channel at the lowest frequency."""
    env, f0 = cfg.envelope, cfg.grid.f_hz
    fl, fh = env.f_min_pu * f0, env.f_max_pu * f0
    p_r, p_l = cfg.reference.p_ref_w, env.p_min_w
    pts = [EnvelopePoint("start", f, a, 1.0, p_r) for f in (fl, fh) for a in (env.vg_min_pu, env.vg_max_pu)]
    pts += [EnvelopePoint("start", fl, env.vg_max_pu, 1.0, p_l), EnvelopePoint("start", fh, env.vg_min_pu, 1.0, p_l)]
    rng = random.Random(seed)
    pts += [EnvelopePoint("start", round(rng.uniform(fl, fh), 4), round(rng.uniform(env.vg_min_pu, env.vg_max_pu), 4),
                          1.0, round(rng.uniform(p_l, p_r), 1)) for _ in range(n_random)]
    pts += [p for p in envelope_points(cfg, 1) if p.kind != "start"]
    out = [point_scenario(cfg, p) for p in pts]
    d = {"name": "env_offset_2V_va", "duration": START_S, "p_ref": p_r, "grid": {"frequency": fl, "amplitude": cfg.grid.vg_v},
         "event": [{"t": 1e-4, "sensor_offset": {"channel": "va", "value": 2.0}}]}
    out.append(parse_scenario(d, "<envelope offset>"))
    return out
