"""Range analysis: the Q format of every controller signal.

Each signal group gets one int32 format ``Q(31 - n).n``: ``n`` fraction bits,
range ``+-2**(31 - n)``. The bound comes from one of two rules:

* ``derived``: provable from the hardware. The measured currents and voltages
  cannot exceed what the ADC's 0..4095 codes mean through the sensor chain;
  after the Clarke and Park transforms a value is at most 2.49 times that
  (``|alpha| + |beta| <= (4/3 + 2/sqrt 3) max``), so the format holds 4 x the
  ADC full scale and those transforms need no saturation.
* ``simulated``: the largest ``|x|`` the float64 reference shows over the
  paper's scenarios, a widening set (cold start at 0 W and at rated power,
  grid frequency -5/+5 %, amplitude -20/+20 %, phase jumps of -40/+40 deg) and
  the operating envelope's share (:func:`pll_codegen.envelope.range_scenarios`:
  its corners, random interior points, starts during a ramp, a trip and reset
  off nominal, a start with a voltage offset), times the margin ``MARGIN``
  (= 2: one bit of headroom). Every operation producing such a signal
  saturates, since the bound is not a proof; an estimate that saturates leaves
  its bounds, which the state machine detects (SYNC restarts, RUN loses lock).

The trigonometric values (Q30) and the binary angles are fixed formats.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from .config import Config, config_to_toml
from .scenario import Event, Scenario, load_scenario

__all__ = ["MARGIN", "GROUPS", "SignalRange", "range_scenarios", "simulate_ranges", "choose_formats",
           "format_table", "analyse"]

MARGIN = 2.0

#: signal group -> (unit, rule, description)
GROUPS: dict[str, tuple[str, str, str]] = {
    "i": ("A", "derived", "currents: abc, alpha-beta, dq (converter and grid), references, errors"),
    "v": ("V", "derived", "PCC voltage abc, alpha-beta, dq; voltage commands"),
    "fz": ("V/H", "simulated", "(v - rg ig)/Lg and the sum of two samples of it"),
    "z": ("A", "simulated", "dynamic extension z (stationary and dq)"),
    "w": ("A", "simulated", "w = -z + J y12 and F[w]"),
    "g": ("A/s", "simulated", "(u1 J - rg/Lg) y12 + y34/Lg and its filtered value"),
    "y": ("A/s", "simulated", "regression output Y and lambda (y12 - F[y12])"),
    "om": ("A or 1", "simulated", "regressor Omega = -[F w | F Phi]"),
    "r": ("", "simulated", "information matrix R (a, b, c, d)"),
    "err": ("A/s", "simulated", "prediction error Y - Omega theta"),
    "rhs": ("", "simulated", "gam Omega^T err"),
    "th": ("1/s or A/s", "simulated", "theta_hat = [w; c1; c2] and its update"),
    "x": ("A/s (V/H)", "simulated", "x_hat = v_g,dq / Lg"),
    "u1": ("rad/s", "simulated", "PLL output u1, its proportional part and integrator"),
    "u": ("V", "simulated", "current-PI output, integrator, feed-forward"),
}


@dataclass(frozen=True)
class SignalRange:
    """The range and format of one signal group."""
    name: str
    unit: str
    rule: str
    seen: float          #: largest |x| seen in simulation
    bound: float         #: the bound the format must hold
    frac: int            #: fraction bits

    @property
    def resolution(self) -> float:
        return 2.0 ** -self.frac

    @property
    def full_scale(self) -> float:
        return 2.0 ** (31 - self.frac)

    @property
    def headroom_db(self) -> float:
        """Full scale over the largest value seen [dB]."""
        return 20.0 * math.log10(self.full_scale / self.seen) if self.seen > 0 else math.inf


def range_scenarios(cfg: Config) -> list[Scenario]:
    """The paper's scenarios, the widening set and the envelope's share."""
    from .grid_envelope import range_scenarios as envelope_share
    out = [load_scenario(n) for n in ("paper_p_step", "paper_f_step", "paper_vg_step")]
    f0, v0, p0 = cfg.grid.f_hz, cfg.grid.vg_v, cfg.reference.p_ref_w

    def scn(name, kind, value, p_ref=p0):
        return Scenario(name=name, duration=0.8, p_ref=p_ref, grid_frequency=f0, grid_amplitude=v0,
                        events=(Event(0.4, kind, value),), description="range analysis")
    out += [
        scn("range_p_0_to_rated", "p_ref", p0, p_ref=0.0),
        scn("range_f_minus5", "grid_frequency", 0.95 * f0),
        scn("range_f_plus5", "grid_frequency", 1.05 * f0),
        scn("range_vg_minus20", "grid_amplitude", 0.8 * v0),
        scn("range_vg_plus20", "grid_amplitude", 1.2 * v0),
        scn("range_jump_plus40", "grid_phase_jump", 40.0),
        scn("range_jump_minus40", "grid_phase_jump", -40.0),
    ]
    return out + envelope_share(cfg)


def simulate_ranges(cfg: Config) -> dict[str, float]:
    """Largest |x| of every signal group over :func:`range_scenarios`, with the
    float64 reference (adaptive PLL of the configured detector)."""
    from host_sim.runner import run_scenario
    from .config import with_overrides
    # the observer's formats are needed whatever PLL runs: analyse the adaptive one
    detector = cfg.pll.kind.split("_", 1)[1]
    cfg = with_overrides(cfg, pll={"kind": f"adaptive_{detector}"})
    seen: dict[str, float] = {}

    def probe(ctrl):
        for name, vals in ctrl.sig.items():
            m = max(abs(v) for v in vals)
            if m > seen.get(name, 0.0):
                seen[name] = m
    for scn in range_scenarios(cfg):
        run_scenario(cfg, scn, "float", probe=probe)
    return seen


def _derived_bounds(cfg: Config) -> dict[str, float]:
    from .sensors import current_chain, voltage_chain
    out = {}
    for name, chain in (("i", current_chain(cfg)), ("v", voltage_chain(cfg))):
        code_max = chain.code_max
        fs = max(abs(0 - chain.code_zero), abs(code_max - chain.code_zero)) * chain.phys_per_lsb
        out[name] = 4.0 * fs
    # the voltage commands include the modulator's reach
    out["v"] = max(out["v"], 4.0 * cfg.converter.vdc_v)
    return out


def _floors(cfg: Config) -> dict[str, float]:
    """Least bounds of simulated groups: the constants each must hold, whatever the runs
    showed (a configuration whose runs never reach RUN shows no voltage command)."""
    from .model import modulator_reach
    w0 = cfg.omega_nom
    return {"u": modulator_reach(cfg), "u1": 2.0 * w0, "th": w0}


def choose_formats(cfg: Config, seen: dict[str, float]) -> dict[str, SignalRange]:
    """Fraction bits of every group from its bound."""
    derived = _derived_bounds(cfg)
    floors = _floors(cfg)
    out = {}
    for name, (unit, rule, _) in GROUPS.items():
        s = seen.get(name, 0.0)
        bound = derived[name] if rule == "derived" else max(s * MARGIN, floors.get(name, 1e-3))
        int_bits = max(0, math.ceil(math.log2(bound)))
        out[name] = SignalRange(name=name, unit=unit, rule=rule, seen=s, bound=bound, frac=31 - int_bits)
    return out


def _cache_key(cfg: Config) -> str:
    from .config import with_overrides
    cfg = with_overrides(cfg, pll={"kind": "adaptive_" + cfg.pll.kind.split("_", 1)[1]})
    h = hashlib.sha256()
    h.update(config_to_toml(cfg).split("\n", 1)[1].encode())
    here = Path(__file__).resolve().parent
    for name in ("model.py", "ranges.py", "powerflow.py", "envelope.py", "scenario.py"):
        h.update((here / name).read_bytes())
    h.update((here.parent / "host_sim" / "plant.py").read_bytes() if (here.parent / "host_sim" / "plant.py").exists()
             else b"")
    return h.hexdigest()[:16]


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pll-codegen"


def analyse(cfg: Config, use_cache: bool = True) -> dict[str, SignalRange]:
    """Simulated ranges (cached on disk by a hash of the configuration and the
    model's source) and the chosen formats."""
    path = _cache_dir() / f"ranges-{_cache_key(cfg)}.json"
    seen = None
    if use_cache and path.is_file():
        try:
            seen = json.loads(path.read_text())
        except (OSError, ValueError):
            seen = None
    if seen is None:
        seen = simulate_ranges(cfg)
        if use_cache:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(seen, sort_keys=True))
            except OSError:
                pass
    return choose_formats(cfg, seen)


def format_table(formats: dict[str, SignalRange]) -> str:
    """Markdown table: signal, unit, range seen, format, resolution, headroom."""
    lines = ["| signal | unit | rule | max abs seen | bound | format | resolution | headroom |",
             "|---|---|---|---|---|---|---|---|"]
    for r in formats.values():
        lines.append(f"| {r.name} | {r.unit} | {r.rule} | {r.seen:.4g} | {r.bound:.4g} | "
                     f"Q{31 - r.frac}.{r.frac} | {r.resolution:.3g} | {r.headroom_db:.1f} dB |")
    lines.append("")
    lines.append("Fixed formats: sin/cos Q30 (Q1.30), angles uint32 binary (2^32 = 2 pi), "
                 "filter and forgetting coefficients Q31.")
    return "\n".join(lines)
