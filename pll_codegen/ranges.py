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

What the result depends on is stated here, so that it can be kept and checked
(:mod:`pll_codegen.range_file`): :func:`relevant_config` (every configuration
field the analysis reads and whose value can change its result) and
:func:`source_digests` (the modules it executes, :data:`ANALYSIS_MODULES`, and the
built-in scenarios it runs). :func:`analyse` caches the simulated ranges on disk
(``~/.cache/pll-codegen/ranges-*.json``) under :func:`analysis_key`, their digest.
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .config import Config, PllConfig, with_overrides
from .model import modulator_reach
from .provenance import write_text_atomic
from .grid_envelope import range_scenarios as envelope_share
from .scenario import Event, Scenario, builtin_names, load_scenario

__all__ = ["MARGIN", "GROUPS", "SignalRange", "range_scenarios", "simulate_ranges", "choose_formats",
           "format_table", "analyse", "ANALYSIS_MODULES", "IRRELEVANT_FIELDS", "relevant_config",
           "source_digests", "analysis_key", "analysed_config"]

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


#: the grid code's stages and the slow plausibility checks held off in the analysis: its
#: runs go beyond the envelope on purpose (a 20 % swell, 40 deg jumps), and a trip would end
#: the very run that shows a signal's largest value
_NO_TRIPS = {"preset": "custom", **{f"{st}_s": 600.0 for st in ("ov1", "ov2", "uv1", "uv2", "of1", "of2",
                                                                 "uf1", "uf2")},
             "rocof_s": 600.0, "i_sum_s": 10.0}


def analysed_config(cfg: Config) -> Config:
    """The configuration the analysis runs, without the grid code's trips (:data:`_NO_TRIPS`):
    an adaptive PLL as configured; any PLL on the PCC voltage (the conventional kinds, the
    baselines) as the default adaptive ATAN-PLL (the paper's gains). The observer's formats
    are needed whatever PLL runs, while a PLL on the PCC voltage moves none by its own gains or
    detector (u1 is clamped to [0, 2 w0], its error is an angle, the baselines' detector states
    are voltages in the derived F_V). Without a bandwidth the damping is unused."""
    pll: dict = {}
    d = PllConfig()
    if not cfg.pll.kind.startswith("adaptive"):
        pll.update(kind="adaptive_atan", kp=d.kp, ki=d.ki, bandwidth_hz=0.0)
    if cfg.pll.bandwidth_hz == 0.0 or "bandwidth_hz" in pll:
        pll["damping"] = d.damping
    return with_overrides(cfg, pll=pll, protection=_NO_TRIPS)


def simulate_ranges(cfg: Config) -> dict[str, float]:
    """Largest |x| of every signal group over :func:`range_scenarios`, with the
    float64 reference (the PLL of analysed_config) in closed loop."""
    from host_sim.closed_loop import run_closed_loop
    from .facts import facts_for
    from .model import FloatController
    cfg = analysed_config(cfg)
    facts = facts_for(cfg)
    seen: dict[str, float] = {}

    def probe(ctrl):
        for name, vals in ctrl.sig.items():
            m = max(abs(v) for v in vals)
            if m > seen.get(name, 0.0):
                seen[name] = m
    for scn in range_scenarios(cfg):
        run_closed_loop(cfg, scn, FloatController(cfg, scn.p_ref, facts=facts), "float", probe=probe, facts=facts)
    return seen


def _derived_bounds(cfg: Config) -> dict[str, float]:
    from .facts import facts_for
    facts = facts_for(cfg)
    out = {}
    for name, chain in (("i", facts.current_chain), ("v", facts.voltage_chain)):
        code_max = chain.code_max
        fs = max(abs(0 - chain.code_zero), abs(code_max - chain.code_zero)) * chain.phys_per_lsb
        out[name] = 4.0 * fs
    # the voltage commands include the modulator's reach
    out["v"] = max(out["v"], 4.0 * cfg.converter.vdc_v)
    return out


def _floors(cfg: Config) -> dict[str, float]:
    """Least bounds of simulated groups: the constants each must hold, whatever the runs
    showed (a configuration whose runs never reach RUN shows no voltage command)."""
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


#: the modules the analysis executes (the closure of this module's imports, less the
#: packages' __init__; ``tests/test_layers.py`` holds the list to it)
ANALYSIS_MODULES = (
    "pll_codegen.abi", "pll_codegen.board", "pll_codegen.config", "pll_codegen.detectors", "pll_codegen.facts",
    "pll_codegen.frames",
    "pll_codegen.grid_envelope", "pll_codegen.model", "pll_codegen.powerflow", "pll_codegen.ranges",
    "pll_codegen.provenance", "pll_codegen.scenario", "pll_codegen.sensors", "host_sim.closed_loop",
    "host_sim.plant",
)

#: configuration fields the analysis does not depend on, and why; every other field is
#: relevant (``tests/test_range_file.py`` checks that changing these leaves a run unchanged)
IRRELEVANT_FIELDS = {
    "board.dead_time_ns": "the plant's converter switches ideally: only TIM1's DTG register",
    "board.bkin_active_high": "the break input's polarity: wiring",
    "board.iwdg_timeout_ms": "the watchdog",
    "reference.q_max_var": "the operator link's limit on Q (set_power); the analysis runs the configured reference",
    "board.pwm_pins": "wiring",
    "board.bkin_pin": "wiring",
    "adc.sample_cycles": "the ADC's sample time (the model samples at the turning point)",
    **{f"adc.ch_{c}": "wiring (the ADC channel)" for c in ("ia", "ib", "ic", "iga", "igb", "igc", "va", "vb", "vc",
                                                           "vdc")},
    "board.enable_pin": "wiring", "board.enable_active_high": "the enable input's polarity: wiring",
    **{f"board.{f}": "the operator link (wiring, its rate)" for f in ("link_usart", "link_tx_pin", "link_rx_pin",
                                                                     "link_baud")},
    **{f"vdc_sensor.{f}": "the float model reads the DC link without the sensor chain" for f in
       ("r_top_ohm", "r_bottom_ohm", "amc_input_ohm", "amc_gain", "amc_linear_v", "amc_clip_v", "diffamp_gain",
        "offset_v")},
    **{f"protection.{f}": "held off in the analysis (analysed_config)" for f in
       ("preset", "ov1_pu", "ov1_s", "ov2_pu", "ov2_s", "uv1_pu", "uv1_s", "uv2_pu", "uv2_s", "of1_hz", "of1_s",
        "of2_hz", "of2_s", "uf1_hz", "uf1_s", "uf2_hz", "uf2_s", "rocof_hz_s", "rocof_s", "rocof_window_s",
        "v_meas_s", "f_meas_s", "i_sum_a", "i_sum_s")},
    "protection.offset_window_lsb": "the analysis's sensors have no offset: the calibration window never acts",
    **{f"budget.{f}": "what bench and the report judge against" for f in
       ("isr_instructions_max", "isr_instructions_bound_max", "isr_instructions_aim", "cpu_load_max_pct",
        "flash_bytes_max", "ram_bytes_max")},
}


def relevant_config(cfg: Config) -> dict[str, object]:
    """``{"section.field": value}`` of every field the analysis's result depends on, in the
    configuration's order; ``pll.kind`` as analysed (:func:`analysed_config`)."""
    out: dict[str, object] = {}
    for sec in dataclasses.fields(cfg):
        if sec.name == "source":
            continue
        obj = getattr(analysed_config(cfg) if sec.name == "pll" else cfg, sec.name)
        for f in dataclasses.fields(obj):
            key = f"{sec.name}.{f.name}"
            if key not in IRRELEVANT_FIELDS:
                out[key] = getattr(obj, f.name)
    return out


def _module_path(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:          # pragma: no cover - an installation without sources
        raise RuntimeError(f"the source of {name} is not found")
    return Path(spec.origin)


def source_digests() -> dict[str, str]:
    """``{"pll_codegen/model.py": sha256, ...}`` of the modules the analysis executes and of
    the built-in scenarios it runs."""
    out = {}
    for name in ANALYSIS_MODULES:
        out[name.replace(".", "/") + ".py"] = hashlib.sha256(_module_path(name).read_bytes()).hexdigest()
    scenarios = resources.files("pll_codegen.data.scenarios")
    for name in builtin_names():
        out[f"pll_codegen/data/scenarios/{name}.toml"] = hashlib.sha256(
            scenarios.joinpath(f"{name}.toml").read_bytes()).hexdigest()
    return dict(sorted(out.items()))


def analysis_key(cfg: Config, sources: dict[str, str] | None = None) -> str:
    """Digest of everything the analysis of ``cfg`` depends on: :func:`relevant_config`
    and :func:`source_digests`."""
    h = hashlib.sha256()
    for k, v in relevant_config(cfg).items():
        h.update(f"{k}={v!r}\n".encode())
    for k, v in (source_digests() if sources is None else sources).items():
        h.update(f"{k}:{v}\n".encode())
    return h.hexdigest()


def _cache_dir() -> Path:
    from .provenance import cache_dir
    return cache_dir()


def cache_path(cfg: Config) -> Path:
    """Where :func:`analyse` keeps the simulated ranges of ``cfg``."""
    return _cache_dir() / f"ranges-{analysis_key(cfg)[:16]}.json"


def analyse(cfg: Config, use_cache: bool = True) -> dict[str, SignalRange]:
    """Simulated ranges (cached on disk under :func:`analysis_key`) and the chosen formats."""
    path = cache_path(cfg)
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
                write_text_atomic(path, json.dumps(seen, sort_keys=True))   # parallel test workers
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
