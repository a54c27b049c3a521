"""The robustness battery: grid disturbances, faults and sensor errors.

``pll-codegen battery`` runs every case of :data:`CASES` with every PLL of
:func:`battery_plls` and writes a table (Markdown and JSON): relock time after the
event (phase error back within ``RELOCK_TOL_DEG`` for the rest of the run), peak
converter phase current, trip, final errors (means over the last 50 ms) and the
steady ripple of the phase error (peak to peak over the last 200 ms).

The PLLs: the adaptive ATAN-PLL as configured (the paper's gains by default); at
one common bandwidth (:func:`battery_bandwidth_hz`) the adaptive ATAN-PLL and the
industry's baselines SRF, DDSRF and DSOGI on the PCC voltage; and the paper's
conventional ATAN-PLL at the configured gains, the comparison the paper makes.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import Config, with_overrides
from .scenario import parse_scenario
from .stability import BANDWIDTH_MARGIN, common_bandwidth_hz as battery_bandwidth_hz

__all__ = ["Case", "CASES", "KINDS", "RELOCK_TOL_DEG", "run_battery", "battery_markdown", "case_config",
           "case_configs", "derived_configs", "battery_plls", "battery_bandwidth_hz", "BANDWIDTH_MARGIN", "scr",
           "battery_summary_markdown"]

RELOCK_TOL_DEG = 2.0
T_EVENT = 0.5


@dataclass(frozen=True)
class Case:
    """One battery case: events after a settled start, and config overrides."""
    name: str
    what: str
    events: tuple = ()
    duration: float = 1.2
    plant: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    grid_f_pu: float = 1.0      #: grid frequency of the run, per unit of the nominal
    p_ref_w: float | None = None    #: the run's initial power [W] (None: reference.p_ref_w)
    relock_from_s: float | None = None  #: relock measured from here (None: the first event)


def _ev(kind, value, t=T_EVENT, **kw):
    return {"t": t, kind: value, **kw}


#: t = 1e-4 s puts an event before the INIT calibration ends (present from the start)
CASES: tuple[Case, ...] = (
    Case("phase_jump_p40", "grid phase jump +40 deg", (_ev("grid_phase_jump", 40.0),)),
    Case("phase_jump_m40", "grid phase jump -40 deg", (_ev("grid_phase_jump", -40.0),)),
    Case("sag_50pct_100ms", "50 % voltage sag for 100 ms", (_ev("grid_sag_pct", 50.0, duration=0.1),)),
    Case("swell_15pct_100ms", "15 % voltage swell for 100 ms", (_ev("grid_swell_pct", 15.0, duration=0.1),)),
    Case("harmonics_5_7", "5 % 5th + 5 % 7th harmonic", (_ev("harmonics", [[5, 5.0], [7, 5.0]]),)),
    Case("unbalance_10pct", "10 % negative sequence", (_ev("unbalance_pct", 10.0),)),
    Case("unbalance_2pct", "2 % negative sequence (EN 50160's limit)", (_ev("unbalance_pct", 2.0),)),
    Case("unbalance_5pct_jump_p30", "5 % negative sequence from 0.3 s, then a +30 deg phase jump",
         (_ev("unbalance_pct", 5.0, t=0.3), _ev("grid_phase_jump", 30.0)), relock_from_s=T_EVENT),
    Case("harmonics_en50160", "harmonics at EN 50160's limits: 6 % 5th, 5 % 7th, 3.5 % 11th, 3 % 13th",
         (_ev("harmonics", [[5, 6.0], [7, 5.0], [11, 3.5], [13, 3.0]]),)),
    Case("ramp_p2Hz_s", "frequency ramp +2 Hz/s for 0.5 s", (_ev("grid_frequency_ramp", 2.0, duration=0.5),),
         duration=1.4),
    Case("ramp_m2Hz_s", "frequency ramp -2 Hz/s for 0.5 s", (_ev("grid_frequency_ramp", -2.0, duration=0.5),),
         duration=1.4),
    Case("mismatch_p30pct", "plant Lg and rg 30 % above the controller's, 600 W", (),
         plant={"lg_scale": 1.3, "rg_scale": 1.3}),
    Case("mismatch_m30pct", "plant Lg and rg 30 % below the controller's, 600 W", (),
         plant={"lg_scale": 0.7, "rg_scale": 0.7}),
    Case("mismatch_p30pct_p_step", "plant Lg and rg 30 % above the controller's, power step 300 -> 600 W",
         (_ev("p_ref", 600.0),), plant={"lg_scale": 1.3, "rg_scale": 1.3}, p_ref_w=300.0),
    Case("grid_weaker_scr1p5", "the grid weaker than configured: SCR 1.5 (Lg, rg scaled; the controller "
         "told the configured ones)", (), plant={"scr": 1.5}),
    Case("grid_stronger_scr5", "the grid stronger than configured: SCR 5", (), plant={"scr": 5.0}),
    Case("offset_1V_va_calibrated", "1 V offset on v_a from the start, rejected by the DC-rejecting stage",
         (_ev("sensor_offset", {"channel": "va", "value": 1.0}, t=1e-4),)),
    Case("offset_1V_va_uncalibrated", "1 V offset on v_a from the start, calibration off (the DC-rejecting "
         "stage alone)",
         (_ev("sensor_offset", {"channel": "va", "value": 1.0}, t=1e-4),), config={"startup": {"calibrate": False}}),
    Case("offset_1V_va_no_dc_block", "1 V offset on v_a from the start, DC-rejecting stage off (the paper's "
         "observer)", (_ev("sensor_offset", {"channel": "va", "value": 1.0}, t=1e-4),),
         config={"ls": {"dc_block_rad_s": 0.0}}),
    Case("offset_2V_vb_49Hz", "2 V offset on v_b from the start, grid at 0.98 f_nom",
         (_ev("sensor_offset", {"channel": "vb", "value": 2.0}, t=1e-4),), grid_f_pu=0.98),
    Case("offset_50mA_ia_calibrated", "50 mA offset on i_a from the start, removed by the INIT calibration",
         (_ev("sensor_offset", {"channel": "ia", "value": 0.05}, t=1e-4),)),
    Case("offset_50mA_iga", "50 mA offset on i_ga from the start (rejected by the DC-rejecting stage)",
         (_ev("sensor_offset", {"channel": "iga", "value": 0.05}, t=1e-4),)),
    Case("offset_1V_va_after_start", "1 V offset on v_a appearing at 0.5 s (after the calibration)",
         (_ev("sensor_offset", {"channel": "va", "value": 1.0}),)),
    Case("adc_noise_2lsb", "2 LSB rms noise on every ADC channel", (_ev("adc_noise_lsb", 2.0, t=1e-4),)),
    Case("pcc_short_1ohm", "1 ohm short circuit at the PCC for 50 ms", (_ev("pcc_short_ohm", 1.0, duration=0.05),),
         duration=0.8),
    Case("stuck_ia", "converter current sensor a stuck", (_ev("sensor_stuck", "ia"),), duration=0.8),
    Case("dead_ia_midrail", "converter current sensor a dead from the start, its level shifter at mid-rail "
         "(calibrates as a good zero; the current sum names it in RUN)", (_ev("sensor_stuck", "ia", t=1e-4),),
         duration=0.8),
    Case("offset_1A_ia_at_calibration", "1 A offset on i_a from the start: a zero code outside "
         "protection.offset_window_lsb", (_ev("sensor_offset", {"channel": "ia", "value": 1.0}, t=1e-4),),
         duration=0.3),
)


def scr(cfg: Config, lg_scale: float = 1.0, rg_scale: float = 1.0) -> float:
    """The short-circuit ratio of the grid at the PCC's rated power: 3/2 Vg^2 / |Zg| over
    ``reference.p_ref_w`` (Zg = rg + j w0 Lg, scaled)."""
    z = abs(complex(rg_scale * cfg.plant.rg_ohm, lg_scale * cfg.omega_nom * cfg.plant.lg_h))
    return 1.5 * cfg.grid.vg_v ** 2 / z / cfg.reference.p_ref_w


def _scenario(case: Case, cfg: Config) -> dict:
    d = {"name": case.name, "description": case.what, "duration": case.duration,
         "p_ref": cfg.reference.p_ref_w if case.p_ref_w is None else case.p_ref_w,
         "grid": {"frequency": cfg.grid.f_hz * case.grid_f_pu, "amplitude": cfg.grid.vg_v},
         "event": [dict(e) for e in case.events]}
    if case.plant:
        plant = dict(case.plant)
        if "scr" in plant:
            k = scr(cfg) / plant.pop("scr")        # the same X/R, the impedance scaled
            plant.update(lg_scale=k, rg_scale=k)
        d["plant"] = plant
    return d


#: the PLL kinds the battery runs (:func:`battery_plls` gives their settings and labels; the
#: rows of battery.json are told apart by ``label``: the adaptive kind runs three times)
KINDS = ("adaptive_atan", "srf", "ddsrf", "dsogi", "conventional_atan")

#: the positive-sequence filter's bandwidth of the battery's "adaptive + PSC" [rad/s]
PSC_RAD_S = 200.0


def battery_plls(cfg: Config, bandwidth_hz: float | None = None) -> tuple[tuple[str, dict], ...]:
    """``((label, overrides), ...)``: the PLLs every case runs with (``overrides``: the pll
    section's, or sections' tables). The adaptive ATAN-PLL and the paper's conventional one at
    the configured gains (``pll.kp, pll.ki``), the adaptive one also with the positive-sequence
    filter (``ls.psc_rad_s`` = :data:`PSC_RAD_S`, off by default) and with the grid impedance
    identified on line (``zg.estimate``, off by default), and at the common bandwidth
    (:func:`battery_bandwidth_hz`) the adaptive ATAN-PLL and the baselines. A stated
    ``pll.bandwidth_hz`` is used as it is: a baseline unstable there runs, and shows it."""
    b = battery_bandwidth_hz(cfg) if bandwidth_hz is None else bandwidth_hz
    gains = f"Kp {cfg.pll.kp:g}, Ki {cfg.pll.ki:g}"
    at = f"{b:g} Hz"
    return ((f"adaptive ({gains})", {"kind": "adaptive_atan", "bandwidth_hz": 0.0}),
            (f"adaptive + PSC ({gains})", {"pll": {"kind": "adaptive_atan", "bandwidth_hz": 0.0},
                                           "ls": {"psc_rad_s": PSC_RAD_S}}),
            (f"adaptive + Zg ({gains})", {"pll": {"kind": "adaptive_atan", "bandwidth_hz": 0.0},
                                          "zg": {"estimate": True}}),
            (f"adaptive {at}", {"kind": "adaptive_atan", "bandwidth_hz": b}),
            (f"SRF {at}", {"kind": "srf", "bandwidth_hz": b}),
            (f"DDSRF {at}", {"kind": "ddsrf", "bandwidth_hz": b}),
            (f"DSOGI {at}", {"kind": "dsogi", "bandwidth_hz": b}),
            (f"conventional ({gains})", {"kind": "conventional_atan", "bandwidth_hz": 0.0}))


def _sections(kind) -> dict:
    """A PLL of the battery as sections' overrides: a kind's name (the configured gains), a pll
    table, or tables per section (``battery_plls``)."""
    if not isinstance(kind, dict):
        return {"pll": {"kind": kind}}
    return {k: dict(v) for k, v in kind.items()} if "pll" in kind else {"pll": dict(kind)}


def case_config(cfg: Config, case: Case, kind) -> Config:
    """The configuration a case runs with the PLL ``kind`` (a kind's name, or the overrides of
    :func:`battery_plls`), the case's own overrides on top."""
    over = _sections(kind)
    for sec, table in case.config.items():
        over[sec] = {**over.get(sec, {}), **table}
    return with_overrides(cfg, **over)


def case_configs(cfg: Config, cases=CASES, kinds=None) -> list[Config]:
    """Every configuration :func:`run_battery` runs (each once, in order of first use); ``kinds``:
    kinds' names or pll overrides (default: :func:`battery_plls`)."""
    kinds = [o for _, o in battery_plls(cfg)] if kinds is None else kinds
    out: list[Config] = []
    for case in cases:
        for kind in kinds:
            c = case_config(cfg, case, kind)
            if c not in out:
                out.append(c)
    return out


def derived_configs(cfg: Config) -> list[tuple[str, Config]]:
    """``[(name, cfg)]``: the configurations the battery runs other than ``cfg`` (each that the
    range analysis tells apart needs its own analysis and its own C): the cases that change the
    configuration, then every other PLL of :func:`battery_plls` on the configuration and on those
    cases (the baselines and the conventional PLL are analysed as the first, so only the adaptive
    PLL at the common bandwidth adds entries)."""
    with_config = [case for case in CASES if case.config]
    out = [(f"battery {case.name}", with_overrides(cfg, **case.config)) for case in with_config]
    for label, pll in battery_plls(cfg)[1:]:
        out.append((f"battery {label}", with_overrides(cfg, **_sections(pll))))
        out += [(f"battery {case.name}, {label}", case_config(cfg, case, pll)) for case in with_config]
    return out


def run_case(cfg: Config, case: Case, kind, controller: str, label: str | None = None) -> dict:
    """Run one case with the PLL ``kind`` (a name, or pll overrides); returns its row of figures."""
    from host_sim.metrics import compute_metrics, settle_time
    from host_sim.runner import run_scenario
    c = case_config(cfg, case, kind)
    scn = parse_scenario(_scenario(case, c), f"<battery {case.name}>")
    res = run_scenario(c, scn, controller)
    m = compute_metrics(res)
    ts = c.ts_s
    d = res.data
    # relock after the event; for a case present from the start, the start-up lock
    t_ev = case.events[0]["t"] if case.events and case.events[0]["t"] >= 0.1 else 0.0
    if case.relock_from_s is not None:
        t_ev = case.relock_from_s
    k_ev = int(round(t_ev / ts))
    relock = settle_time(np.abs(d["phi_err_deg"][k_ev:]) < RELOCK_TOL_DEG, ts)
    tail = d["phi_err_deg"][-int(round(0.2 / ts)):]
    f = m["final"]
    return {
        "case": case.name, "what": case.what, "pll": c.pll.kind, "label": label or c.pll.kind,
        "kp": round(c.pll_gains[0], 4), "ki": round(c.pll_gains[1], 2), "bandwidth_hz": c.pll.bandwidth_hz,
        "psc_rad_s": c.ls.psc_rad_s,
        "controller": controller, "t_event_s": t_ev,
        "relock_s": None if relock is None else round(relock, 5),
        "i_peak_a": m["i_peak_a"], "tripped": m["tripped"], "faults": m["faults"], "trip_t_s": m["trip_t_s"],
        "phi_err_deg": f["phi_err_deg"], "f_err_hz": f["f_err_hz"], "vg_err_pct": f["vg_err_pct"],
        "i_err_pct": f["i_err_pct"], "ripple_pp_deg": round(float(np.ptp(tail)), 5),
        "limit_a": c.protection.i_trip_a, "hw_limit_a": c.protection.i_hw_trip_a,
        "zg_state": m["zg_state"], "zg_rg_ohm": m["zg_rg_ohm"], "zg_lg_h": m["zg_lg_h"],
    }


def run_battery(cfg: Config, controller: str = "sil", kinds=None,
                cases=CASES, progress=None) -> list[dict]:
    """Every case with every PLL: ``kinds`` names (the configured gains) or ``(label, pll
    overrides)`` pairs; default :func:`battery_plls`."""
    plls = battery_plls(cfg) if kinds is None else [k if isinstance(k, tuple) else (k, {"kind": k}) for k in kinds]
    rows = []
    for case in cases:
        for label, kind in plls:
            rows.append(run_case(cfg, case, kind, controller, label))
            if progress:
                progress(rows[-1])
    return rows


def _f(x, nd=3):
    if x is None:
        return "never"
    return f"{x:.{nd}g}" if isinstance(x, float) else str(x)


def battery_markdown(rows: list[dict]) -> str:
    """The battery table."""
    lines = [f"Relock: time after the event (0.5 s, or the start for cases present from the start) until "
             f"|phi - phi_ref| < {RELOCK_TOL_DEG:g} deg for the rest of the run. Ripple: peak to peak of the "
             "phase error over the last 200 ms. Final values: means over the last 50 ms. Peak current: the "
             "largest converter phase current, sub-steps included.", "",
             "| case | PLL | relock [s] | ripple p-p [deg] | final phi err [deg] | f err [Hz] | Vg err [%] "
             "| i err [%] | peak i [A] | trip |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        trip = f"{r['trip_t_s']:g} s: {', '.join(r['faults'])}" if r["tripped"] else "no"
        lines.append(f"| {r['case']} | {r.get('label', r['pll'])} | {_f(r['relock_s'])} | {_f(r['ripple_pp_deg'])} "
                     f"| {_f(r['phi_err_deg'])} | {_f(r['f_err_hz'])} | {_f(r['vg_err_pct'])} "
                     f"| {_f(r['i_err_pct'])} | {_f(r['i_peak_a'])} | {trip} |")
    return "\n".join(lines) + "\n"


def _cell(r: dict) -> str:
    """One case with one PLL, in a few characters: the relock [s], the ripple [deg p-p], a trip."""
    out = f"{_f(r['relock_s'])} / {_f(r['ripple_pp_deg'], 2)}"
    if abs(r["phi_err_deg"]) >= 1.0 and not r["tripped"]:      # after a trip: no power flow
        out += f" / bias {r['phi_err_deg']:.1f}"
    if r["tripped"]:
        out += f" / {', '.join(r['faults'])}"
    return out


def battery_summary_markdown(rows: list[dict]) -> str:
    """The battery as one row per case and one column per PLL: relock [s] / ripple p-p [deg],
    then the final phase error when it is 1 deg or more and the trip's faults."""
    labels: list[str] = []
    cases: list[str] = []
    cell: dict = {}
    for r in rows:
        lab = r.get("label", r["pll"])
        if lab not in labels:
            labels.append(lab)
        if r["case"] not in cases:
            cases.append(r["case"])
        cell[r["case"], lab] = _cell(r)
    lines = [f"Each cell: relock [s] (never: not within {RELOCK_TOL_DEG:g} deg to the end) / ripple p-p over the "
             "last 200 ms [deg]; then the final phase error when 1 deg or more and no trip (bias [deg]), or "
             "the trip.", "",
             "| case | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for c in cases:
        lines.append(f"| {c} | " + " | ".join(cell.get((c, lab), "-") for lab in labels) + " |")
    return "\n".join(lines) + "\n"


def write_battery(rows: list[dict], out: Path) -> tuple[Path, Path]:
    """``battery.md`` and ``battery.json`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from .emit import write_text_atomic
    md = out / "battery.md"
    write_text_atomic(md, "# Robustness battery\n\n## Summary\n\n" + battery_summary_markdown(rows)
                      + "\n## Every figure\n\n" + battery_markdown(rows))
    js = out / "battery.json"
    write_text_atomic(js, json.dumps(rows, indent=2) + "\n")
    return md, js
