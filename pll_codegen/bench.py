"""Benchmark: simulation speed of every controller and the control ISR's cost on the target.

:func:`run_bench` runs one scenario (default ``paper_vg_step``, 2.5 s) in closed loop
with each controller implementation and reports its real-time factor (simulated
seconds per wall-clock second; > 1 is faster than real time):

* ``rtf_float``: the float64 reference model;
* ``rtf_fixed``: the Python integer (golden) model on ADC codes;
* ``rtf_sil``: the generated C built for the host (cffi);
* ``rtf_pil``: the firmware ELF on an emulated Cortex-M4 (unicorn), at the ISR level
  (:class:`host_sim.pil.PilStep` with ``level="isr"``: the firmware booted through its
  reset handler, then its real ``ADC_IRQHandler`` once per sample against modelled ADC
  and TIM1 registers), with the instruction and cycle accounting on.

A run can be limited to a prefix of the scenario (``fixed_seconds``,
``pil_seconds``); ``*_rtf_basis_s`` in the result says how many simulated seconds each
factor was measured over. The ISR cost keys come from the PIL run:
``isr_instructions_max`` / ``_mean`` (executed instructions per ISR, IT-skipped ones
included), ``isr_cycles_est_max`` / ``_mean`` (the cycle model of
:mod:`host_sim.pil`, zero flash wait states, exception entry and return included) and
``cpu_load_est_pct`` = worst-case cycles / (168 MHz / f_pwm). The ART-cache model's
figures (``isr_cycles_art_prefetch_max`` ...) and the per-function profile are added.
Memory figures come from :func:`pll_codegen.elfcheck.firmware_report`:
``flash_bytes``, ``ram_bytes`` (.data + .bss + the linker's stack reserve) and
``stack_bytes_isr`` (static worst case of the ISR's call tree from the ``.su`` files
plus the extended exception frame); ``stack_bytes_isr_measured`` is the deepest stack
the PIL run saw (painted stack, without the hardware frame).

``paper_vg_step`` never limits the current controller's output, the costliest path of the
ISR. A second, short PIL run (:data:`LIMIT_SCENARIO`: a cold start at 600 W and a phase
jump, where the limit acts during the current ramp) gives ``isr_instructions_max_limit``,
``isr_cycles_est_max_limit`` and ``limit_samples`` (samples with the output limited);
``isr_instructions_max_all`` is the larger of the two worst cases, ``cpu_load_est_pct_all``
the larger of the two loads.

Budget: the ``[budget]`` section of the configuration states what the firmware may
cost (:class:`pll_codegen.config.BudgetConfig`). ``budget`` in the result holds it,
``budget_checks`` judges each field against its figure (:func:`budget_checks`: the
worst-case ISR over both runs, the worst load, flash and RAM), ``budget_met`` says
whether every limit holds (None when a figure was not measured); the table ends with
one line per field (:func:`budget_text`). The aim is reported, never a failure.

With ``kinds=True`` (the CLI's default; ``--no-kinds`` leaves it out), ``isr_by_kind`` holds
the ISR's cost with every other PLL kind (:func:`kind_costs`: the conventional ATAN-PLL and the
SRF, DDSRF and DSOGI baselines at the common bandwidth, each built and run in PIL over
:data:`LIMIT_SCENARIO`, with its static bound), beside the configuration's own over the same run.

CLI: ``pll-codegen bench [--out FILE] [--no-kinds]`` calls ``run_bench(cfg, out=FILE, kinds=...)``.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Callable

from . import abi
from .config import BudgetConfig, Config

__all__ = ["run_bench", "format_bench", "BENCH_KEYS", "LIMIT_SCENARIO", "CLASSES_SCENARIO", "isr_classes",
           "kind_costs", "KIND_COSTS",
           "BUDGET_FIGURES", "budget_checks",
           "budget_text"]

#: the keys every result has (values may be None when a part could not run)
BENCH_KEYS = ("isr_instructions_max", "isr_instructions_mean", "isr_cycles_est_max", "cpu_load_est_pct",
              "stack_bytes_isr", "flash_bytes", "ram_bytes", "rtf_float", "rtf_fixed", "rtf_sil", "rtf_pil")


#: a short run that drives the current controller into its voltage limit (the costliest ISR
#: path): a cold start at 600 W, then a 20 deg grid phase jump (tests/test_pil.py runs it too)
LIMIT_SCENARIO = {
    "name": "pil_limit",
    "description": "PIL: 600 W cold start (the voltage limit acts during the ramp), grid phase jump of 20 deg at 0.2 s",
    "duration": 0.3,
    "p_ref": 600.0,
    "grid": {"frequency": 50.0, "amplitude": 310.2687},
    "event": [{"t": 0.2, "grid_phase_jump": 20.0}],
}


#: a short run through the paths the limit run does not take: the calibration's end
#: (INIT -> SYNC), a trip (a DC over-voltage in RUN: the fault path), the acknowledge
#: (FAULT -> READY, the break latch re-armed) and a second start
CLASSES_SCENARIO = {
    "name": "pil_classes",
    "description": "PIL: 600 W cold start, the DC source to 900 V at 0.25 s (dc_overvoltage), back to 700 V at "
                   "0.3 s, acknowledge and restart at 0.4 s",
    "duration": 0.5,
    "p_ref": 600.0,
    "grid": {"frequency": 50.0, "amplitude": 310.2687},
    "event": [{"t": 0.25, "vdc_v": 900.0}, {"t": 0.3, "vdc_v": 700.0}, {"t": 0.4, "reset": True}],
}


def isr_classes(step, data) -> dict:
    """The largest ISR of each path class in a PIL run (``step``: its PilStep; ``data``: the
    run's columns): ``calibration_end`` (leaving INIT), ``fault`` (entering FAULT),
    ``reset`` (leaving FAULT), ``limit`` (the voltage limit acting), ``run`` (any RUN)."""
    import numpy as np
    ins = np.asarray(step.s_insns)
    state = np.asarray(data["state"]).astype(int)
    ins = ins[-len(state):]                             # the boot's step before t = 0 aside
    prev = np.r_[abi.STATE_CODES["READY"], state[:-1]]
    c = abi.STATE_CODES
    masks = {"calibration_end": (prev == c["INIT"]) & (state != c["INIT"]),
             "fault": (state == c["FAULT"]) & (prev != c["FAULT"]),
             "reset": (prev == c["FAULT"]) & (state != c["FAULT"]),
             "limit": np.asarray(data["saturated"]) > 0, "run": state == c["RUN"]}
    return {k: (int(ins[m].max()) if m.any() else None) for k, m in masks.items()}


#: each ``[budget]`` field: (the result keys of its figure, best first; what it is; its unit; limit or aim)
BUDGET_FIGURES = {
    "isr_instructions_max": (("isr_instructions_max_all", "isr_instructions_max"), "worst-case ISR", "instructions",
                             "limit"),
    "isr_instructions_aim": (("isr_instructions_max_all", "isr_instructions_max"), "worst-case ISR", "instructions",
                             "aim"),
    "isr_instructions_bound_max": (("isr_instructions_bound",), "static ISR bound", "instructions", "limit"),
    "cpu_load_max_pct": (("cpu_load_est_pct_all", "cpu_load_est_pct"), "worst-case CPU load", "%", "limit"),
    "flash_bytes_max": (("flash_bytes",), "flash", "B", "limit"),
    "ram_bytes_max": (("ram_bytes",), "RAM", "B", "limit"),
}


def budget_checks(res: dict, budget: BudgetConfig) -> list[dict]:
    """Judge a bench result against the configured budget, one entry per ``[budget]`` field.

    Each entry: ``field`` (``budget.<name>``), ``kind`` (``limit`` or ``aim``), ``budget`` (the
    configured value), ``figure`` (the result key measured, None if none was) and ``measured``,
    ``met`` (None when not measured) and ``excess`` (measured minus budget when over, else 0).
    """
    out = []
    for name, (keys, what, unit, kind) in BUDGET_FIGURES.items():
        limit = getattr(budget, name)
        figure = next((k for k in keys if res.get(k) is not None), None)
        measured = None if figure is None else res[figure]
        met = None if measured is None else measured <= limit
        excess = 0 if not measured or met else measured - limit
        out.append({"field": f"budget.{name}", "kind": kind, "what": what, "unit": unit, "budget": limit,
                    "figure": figure, "measured": measured, "met": met,
                    "excess": round(excess, 3) if isinstance(excess, float) else excess})
    return out


def budget_text(check: dict) -> str:
    """One line for an entry of :func:`budget_checks`, e.g. ``worst-case ISR 1265 instructions
    (isr_instructions_max_all): within the configured budget ([budget] isr_instructions_max = 1300)``."""
    name = check["field"].split(".", 1)[1]
    conf = f"[budget] {name} = {check['budget']!r}"            # as the TOML file writes it
    unit = check["unit"]
    val = lambda v: f"{v:.1f} {unit}" if isinstance(v, float) else f"{v} {unit}"  # noqa: E731
    if check["measured"] is None:
        return f"{check['what']}: not measured (the configured {'aim' if check['kind'] == 'aim' else 'budget'}: {conf})"
    head = f"{check['what']} {val(check['measured'])} ({check['figure']})"
    if check["kind"] == "aim":
        return (f"{head}: the configured aim ({conf}) is reached" if check["met"] else
                f"{head}: the configured aim ({conf}) is not reached ({val(check['excess'])} over)")
    return (f"{head}: within the configured budget ({conf})" if check["met"] else
            f"{head}: EXCEEDS the configured budget ({conf}) by {val(check['excess'])}")


def _judge(res: dict, cfg: Config) -> None:
    """Add ``budget``, ``budget_checks`` and ``budget_met`` to a bench result."""
    res["budget"] = dataclasses.asdict(cfg.budget)
    checks = budget_checks(res, cfg.budget)
    res["budget_checks"] = checks
    limits = [c["met"] for c in checks if c["kind"] == "limit"]
    res["budget_met"] = False if False in limits else (None if None in limits else True)


@contextlib.contextmanager
def _pil_in_runner(made: list):
    """Let ``host_sim.runner.run_scenario`` build ``pil`` / ``pil-isr`` controllers (whether
    or not the runner knows them) and keep the adapters it builds in ``made``."""
    from host_sim import runner
    from host_sim.pil import make_pil_adapter
    orig = runner.make_controller

    def make(kind, cfg, p_ref_w, design=None):
        if kind in ("pil", "pil-isr"):
            a = make_pil_adapter(cfg, p_ref_w, "isr" if kind == "pil-isr" else "step", flash_stats=True)
            made.append(a)
            return a
        return orig(kind, cfg, p_ref_w, design=design)

    runner.make_controller = make
    try:
        yield
    finally:
        runner.make_controller = orig


#: the PLL kinds whose ISR cost the bench measures beside the configuration's own
KIND_COSTS = ("conventional_atan", "srf", "ddsrf", "dsogi")


def kind_costs(cfg: Config, say: Callable[[str], None] = lambda _m: None) -> dict:
    """``{kind: {...}}``: the ISR's cost with each PLL kind of :data:`KIND_COSTS` (the baselines
    at the battery's common bandwidth, :func:`pll_codegen.stability.common_bandwidth_hz`): its
    firmware built, the worst ISR over :data:`LIMIT_SCENARIO` in PIL, the static bound, the
    observer task's when there is one, and the flash."""
    from host_sim.pil import pil_cost_summary
    from host_sim.pil import load_image
    from host_sim.pil.bound import isr_bound
    from host_sim.pil.common import PilError
    from host_sim.runner import run_scenario

    from .config import BASELINE_KINDS, with_overrides
    from .elfcheck import firmware_report
    from .firmware_build import build_firmware
    from .scenario import parse_scenario
    from .stability import common_bandwidth_hz
    b = common_bandwidth_hz(cfg)
    out = {}
    for kind in KIND_COSTS:
        c = with_overrides(cfg, pll={"kind": kind, **({"bandwidth_hz": b} if kind in BASELINE_KINDS else {})})
        say(f"bench: the ISR with pll.kind = {kind} (firmware, PIL over {LIMIT_SCENARIO['name']}, bound)...")
        build = build_firmware(c)
        made: list = []
        with _pil_in_runner(made):
            r = run_scenario(c, parse_scenario(LIMIT_SCENARIO), "pil-isr")
        row = _kind_row(c, pil_cost_summary(made[-1].impl), r.tripped, firmware_report(build).get("flash_bytes"))
        try:
            bd = isr_bound(load_image(build.elf))
            row["isr_instructions_bound"], row["isr_cycles_bound"] = bd.instructions, bd.cycles
        except PilError as e:
            row["isr_instructions_bound"] = row["isr_cycles_bound"] = None
            row["isr_bound_error"] = str(e)
        out[kind] = row
    return out


def _kind_row(cfg: Config, cost: dict, tripped: bool, flash_bytes) -> dict:
    """One kind's entry of ``isr_by_kind`` from its PIL run's cost summary."""
    return {"bandwidth_hz": cfg.pll.bandwidth_hz, "isr_instructions_max": cost["isr_instructions_max"],
            "isr_instructions_mean": round(cost["isr_instructions_mean"], 1),
            "isr_cycles_realistic_max": cost.get("isr_cycles_realistic_max"),
            "cpu_load_est_pct": cost.get("cpu_load_est_pct"), "tripped": tripped, "flash_bytes": flash_bytes,
            "observer_instructions_max": cost.get("observer_instructions_max")}


def _prefix(scn, seconds: float | None):
    if seconds is None or seconds >= scn.duration:
        return scn
    return dataclasses.replace(scn, duration=seconds, events=tuple(e for e in scn.events if e.t < seconds))


def run_bench(cfg: Config, out: str | Path | None = None, *, scenario: str = "paper_vg_step",
              fixed_seconds: float | None = None, pil_seconds: float | None = None,
              controllers: tuple[str, ...] = ("float", "fixed", "sil", "pil"),
              echo: Callable[[str], None] | None = print,
              progress: Callable[[str], None] | None = None, kinds: bool = False) -> dict:
    """Measure the real-time factors and the ISR cost; print a table, write JSON to ``out``.

    Parameters
    ----------
    cfg : Config
    out : path, optional
        JSON output file.
    scenario : str
        Built-in scenario name or path (default ``paper_vg_step``).
    fixed_seconds, pil_seconds : float, optional
        Run only this prefix of the scenario for the Python integer model / the PIL
        (default: the whole scenario).
    controllers : tuple of str
        Which of ``float``, ``fixed``, ``sil``, ``pil`` to run (the others report None).
    echo : callable or None
        Where the table goes (default ``print``; None: silent).
    progress : callable or None
        Called with a line before each stage (the CLI passes one that writes on a terminal only).
    kinds : bool
        Also measure the ISR with every other PLL kind (:func:`kind_costs`, with the PIL):
        ``isr_by_kind``.

    Returns
    -------
    dict
        :data:`BENCH_KEYS` and more (see the module docstring).
    """
    from host_sim.runner import run_scenario

    from .firmware_build import build_firmware
    from .scenario import load_scenario

    say = progress or (lambda _msg: None)
    scn = load_scenario(scenario)
    res: dict = {"scenario": scn.name, "scenario_duration_s": scn.duration, "f_pwm_hz": 1.0 / cfg.ts_s}
    res.update({k: None for k in BENCH_KEYS})
    basis = {"float": None, "fixed": fixed_seconds, "sil": None, "pil": pil_seconds}
    for kind in ("float", "fixed", "sil"):
        if kind not in controllers:
            continue
        s = _prefix(scn, basis[kind])
        say(f"bench: {kind} controller, {s.duration:g} s of {scn.name}...")
        if kind == "sil":
            from host_sim.sil import build_controller
            build_controller(cfg)                       # compile outside the timed run
        t0 = time.perf_counter()
        r = run_scenario(cfg, s, kind)
        wall = time.perf_counter() - t0
        res[f"rtf_{kind}"] = s.duration / wall
        res[f"{kind}_rtf_basis_s"] = s.duration
        res[f"{kind}_wall_s"] = wall
        res[f"{kind}_tripped"] = r.tripped

    say("bench: firmware build...")
    build = build_firmware(cfg)
    try:
        from .elfcheck import firmware_report
        rep = firmware_report(build)
        for k in ("flash_bytes", "ram_bytes", "ram_static_bytes", "ccm_bytes", "stack_bytes_isr",
                  "stack_bytes_isr_basic", "stack_bytes_isr_frames", "stack_bytes_total",
                  "isr_static_instructions"):
            res[k] = rep.get(k)
    except ImportError:  # pragma: no cover - elfcheck ships with the package
        pass

    say("bench: the ISR's static bound (the longest path through its control-flow graph)...")
    try:
        from host_sim.pil import load_image as _load
        from host_sim.pil.bound import isr_bound, path_summary
        from host_sim.pil.common import F_CPU_HZ, PilError
        try:
            b = isr_bound(_load(build.elf))
            res["isr_instructions_bound"] = b.instructions
            res["isr_cycles_bound"] = b.cycles
            res["isr_bound_functions"] = {k: list(v) for k, v in b.functions.items()}
            res["isr_bound_path"] = [[f"{a:#010x}", k, where, call] for a, k, where, call in b.path]
            res["isr_bound_path_top"] = dict(path_summary(b))
        except PilError as e:
            res["isr_instructions_bound"] = res["isr_cycles_bound"] = None
            res["isr_bound_error"] = str(e)
        if cfg.pll.kind.startswith("adaptive"):
            # the observer task (PendSV_Handler: ctrl_observe), bounded the same way; with the
            # ISR's bound, the worst load it allows: N ISRs and one task per N periods
            try:
                ob = isr_bound(_load(build.elf), "PendSV_Handler")
                res["observer_instructions_bound"] = ob.instructions
                res["observer_cycles_bound"] = ob.cycles
                res["observer_bound_path_top"] = dict(path_summary(ob))
                if res.get("isr_cycles_bound") is not None:
                    n = cfg.ls.decimation
                    per = F_CPU_HZ * cfg.ts_s            # cycles per control period
                    res["cpu_load_bound_zero_ws_pct"] = 100.0 * (n * res["isr_cycles_bound"] + ob.cycles) / (n * per)
            except PilError as e:
                res["observer_instructions_bound"] = res["observer_cycles_bound"] = None
                res["observer_bound_error"] = str(e)
    except ImportError:  # pragma: no cover - without unicorn: no host_sim.pil
        res["isr_instructions_bound"] = res["isr_cycles_bound"] = None

    if "pil" in controllers:
        from host_sim.pil import pil_cost_summary
        from host_sim.pil import load_image
        load_image(build.elf)                           # parse the ELF outside the timed run
        s = _prefix(scn, pil_seconds)
        say(f"bench: PIL (the firmware's ISR on an emulated Cortex-M4), {s.duration:g} s of {scn.name}...")
        made: list = []
        with _pil_in_runner(made):
            t0 = time.perf_counter()
            r = run_scenario(cfg, s, "pil-isr")
            wall = time.perf_counter() - t0
        res["rtf_pil"] = s.duration / wall
        res["pil_rtf_basis_s"] = s.duration
        res["pil_wall_s"] = wall
        res["pil_level"] = "isr"
        res["pil_tripped"] = r.tripped
        step = made[-1].impl
        cost = pil_cost_summary(step)
        for k in ("isr_instructions_max", "isr_instructions_mean", "isr_instructions_min", "isr_cycles_est_max",
                  "isr_cycles_est_mean", "isr_cycles_est_max_lo", "isr_cycles_est_max_hi", "cpu_load_est_pct",
                  "cpu_load_est_mean_pct", "cycle_budget", "isr_taken_branches_max", "isr_divisions_max",
                  "isr_cycles_art_prefetch_max", "isr_cycles_art_prefetch_mean", "isr_cycles_art_noprefetch_max",
                  "cpu_load_art_prefetch_pct", "cpu_load_art_noprefetch_pct", "icache_misses_max",
                  "cpu_load_est_zero_ws_pct", "cpu_load_model", "isr_cycles_realistic_max",
                  "isr_cycles_realistic_mean", "dcache_misses_max", "flash_data_reads_max",
                  "flash_code_lines_max", "invocations", "boot_instructions", "flash_acr",
                  "observer_runs", "observer_instructions_max", "observer_instructions_mean",
                  "observer_cycles_est_max", "observer_cycles_realistic_max", "observer_decimation",
                  "observer_deadline_met"):
            if k in cost:
                res[k] = cost[k]
        # revision A: the same code with the prefetch off (clock.c), i.e. the ART model without it
        if cost.get("cpu_load_art_noprefetch_pct") is not None:
            res["cpu_load_est_rev_a_pct"] = cost["cpu_load_art_noprefetch_pct"]
        if "stack_bytes_measured_max" in cost:
            res["stack_bytes_isr_measured"] = cost["stack_bytes_measured_max"]
        res["firmware_isr_cycles_max"] = step.firmware_telemetry()["isr_cycles_max"]
        prof = step.profile()
        res["isr_profile_inclusive"] = {k: round(v, 1) for k, v in list(prof["inclusive"].items())[:16]}
        res["isr_profile_observer"] = {k: round(v, 1) for k, v in prof["observer_sections"].items()}
        res["cycle_model"] = dataclasses.asdict(step.model)

        from .scenario import parse_scenario
        say(f"bench: PIL, {LIMIT_SCENARIO['name']} (the voltage limit acting)...")
        made = []
        with _pil_in_runner(made):
            r = run_scenario(cfg, parse_scenario(LIMIT_SCENARIO), "pil-isr")
        lim = pil_cost_summary(made[-1].impl)
        lim_tripped = r.tripped
        res["isr_instructions_max_limit"] = lim["isr_instructions_max"]
        res["isr_cycles_est_max_limit"] = lim["isr_cycles_est_max"]
        res["isr_cycles_realistic_max_limit"] = lim.get("isr_cycles_realistic_max")
        res["limit_samples"] = int(sum(1 for v in r.data["saturated"] if v > 0))
        by_class = isr_classes(made[-1].impl, r.data)
        say(f"bench: PIL, {CLASSES_SCENARIO['name']} (calibration end, a trip, the acknowledge)...")
        made = []
        with _pil_in_runner(made):
            r = run_scenario(cfg, parse_scenario(CLASSES_SCENARIO), "pil-isr")
        cls = pil_cost_summary(made[-1].impl)
        for k, v in isr_classes(made[-1].impl, r.data).items():
            if v is not None:
                by_class[k] = max(v, by_class.get(k) or 0)
        res["isr_instructions_by_class"] = by_class
        res["isr_instructions_max_classes"] = cls["isr_instructions_max"]
        res["isr_instructions_max_all"] = max(res["isr_instructions_max"], lim["isr_instructions_max"],
                                              cls["isr_instructions_max"])
        if res.get("cycle_budget") and res.get("cpu_load_est_pct") is not None:
            res["cpu_load_est_pct_all"] = max(res["cpu_load_est_pct"], lim["cpu_load_est_pct"],
                                              cls["cpu_load_est_pct"])
            res["cpu_load_est_zero_ws_pct_all"] = max(res.get("cpu_load_est_zero_ws_pct", 0.0),
                                                      lim["cpu_load_est_zero_ws_pct"], cls["cpu_load_est_zero_ws_pct"])
        obs = [c["observer_instructions_max"] for c in (res, lim, cls) if c.get("observer_instructions_max")]
        if obs:
            res["observer_instructions_max_all"] = max(obs)
            res["observer_deadline_met_all"] = all(c.get("observer_deadline_met", True) for c in (res, lim, cls))
        if kinds:
            own = _kind_row(cfg, lim, lim_tripped, res.get("flash_bytes"))
            own.update(isr_instructions_bound=res.get("isr_instructions_bound"),
                       isr_cycles_bound=res.get("isr_cycles_bound"),
                       observer_instructions_bound=res.get("observer_instructions_bound"))
            res["isr_by_kind"] = {cfg.pll.kind: own}
            res["isr_by_kind"].update({k: v for k, v in kind_costs(cfg, say).items() if k != cfg.pll.kind})

    _judge(res, cfg)

    if echo is not None:
        echo(format_bench(res))
    if out is not None:
        from .emit import write_text_atomic
        write_text_atomic(Path(out), json.dumps(res, indent=2, sort_keys=False) + "\n")
    return res


def format_bench(res: dict) -> str:
    """The result of :func:`run_bench` as a text table."""
    def f(v, fmt="{:.3g}"):
        return "-" if v is None else (fmt.format(v) if isinstance(v, float) else str(v))

    rows = [("scenario", f"{res['scenario']} ({res['scenario_duration_s']:g} s)")]
    for kind in ("float", "fixed", "sil", "pil"):
        b = res.get(f"{kind}_rtf_basis_s")
        rows.append((f"rtf_{kind}", f(res.get(f"rtf_{kind}")) + (f"  (over {b:g} s)" if b is not None else "")))
    g = res.get
    refill = (f"  (refill 1..3: {g('isr_cycles_est_max_lo')}..{g('isr_cycles_est_max_hi')})"
              if g("isr_cycles_est_max_lo") is not None else "")
    budget = f" % of {g('cycle_budget'):.0f} cycles" if g("cycle_budget") else ""
    rows += [
        ("isr_instructions_max / mean", f"{f(g('isr_instructions_max'))} / {f(g('isr_instructions_mean'), '{:.0f}')}"),
        ("isr_cycles_est_max / mean", f"{f(g('isr_cycles_est_max'))} / {f(g('isr_cycles_est_mean'), '{:.0f}')}"
         + refill),
        ("with the voltage limit acting", f"{f(g('isr_instructions_max_limit'))} instructions, "
         f"{f(g('isr_cycles_est_max_limit'))} cycles ({f(g('limit_samples'))} limited samples of "
         f"{LIMIT_SCENARIO['name']})"),
        ("worst ISR by path class", ", ".join(f"{k} {v}" for k, v in (g("isr_instructions_by_class") or {}).items())
         + f" (runs {LIMIT_SCENARIO['name']}, {CLASSES_SCENARIO['name']})"),
        ("isr_instructions_bound / isr_cycles_bound", f"{f(g('isr_instructions_bound'))} / "
         f"{f(g('isr_cycles_bound'))} (the longest path of the control-flow graph; zero wait states)"
         + (f" - not computed: {g('isr_bound_error')}" if g("isr_bound_error") else "")),
        ("cpu_load_est_pct (realistic)", f(g("cpu_load_est_pct"), "{:.1f}") + budget
         + (" (N control ISRs and one observer task per N periods)" if g("observer_decimation") else "")
         + (f"; {g('cpu_load_model')}" if g("cpu_load_model") else "")),
        ("cpu_load_est_zero_ws_pct", f(g("cpu_load_est_zero_ws_pct"), "{:.1f}") + " % (zero wait states); "
         f"revision A (no prefetch): {f(g('cpu_load_est_rev_a_pct'), '{:.1f}')} %"),
        ("with ART model (prefetch / none)",
         f"{f(g('isr_cycles_art_prefetch_max'))} / {f(g('isr_cycles_art_noprefetch_max'))} cycles, "
         f"{f(g('cpu_load_art_prefetch_pct'), '{:.1f}')} / {f(g('cpu_load_art_noprefetch_pct'), '{:.1f}')} %"),
        ("observer task (every N periods)",
         "-" if g("observer_instructions_max") is None else
         f"N = {g('observer_decimation')}: {f(g('observer_instructions_max_all') or g('observer_instructions_max'))}"
         f" instructions max, {f(g('observer_cycles_realistic_max'))} cycles (realistic); bound "
         f"{f(g('observer_instructions_bound'))} instructions / {f(g('observer_cycles_bound'))} cycles; "
         f"deadline {'met' if g('observer_deadline_met_all', g('observer_deadline_met')) else 'MISSED'}"),
        *((f"ISR with pll.kind = {k}" + (f" ({v['bandwidth_hz']:g} Hz)" if v["bandwidth_hz"] else ""),
           f"{f(v['isr_instructions_max'])} instructions max over {LIMIT_SCENARIO['name']}, mean "
           f"{f(v['isr_instructions_mean'], '{:.0f}')}; bound {f(v['isr_instructions_bound'])}; flash "
           f"{f(v['flash_bytes'])} B" + (f"; observer task {v['observer_instructions_max']}"
                                         if v.get("observer_instructions_max") else ""))
          for k, v in (g("isr_by_kind") or {}).items()),
        ("stack_bytes_isr (static / measured)", f"{f(g('stack_bytes_isr'))} / {f(g('stack_bytes_isr_measured'))}"),
        ("flash_bytes", f(res["flash_bytes"])),
        ("ram_bytes", f(res["ram_bytes"])),
    ]
    w = max(len(k) for k, _ in rows)
    lines = [f"{k:<{w}}  {v}" for k, v in rows]
    lines += [f"budget: {budget_text(c)}" for c in res.get("budget_checks", ())]
    if res.get("isr_profile_inclusive"):
        lines.append("profile (instructions per control period, the observer task's spread; inclusive): " + ", ".join(
            f"{k} {v:.0f}" for k, v in list(res["isr_profile_inclusive"].items())[:10]))
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    from .config import load_config
    run_bench(load_config(), sys.argv[1] if len(sys.argv) > 1 else None)
