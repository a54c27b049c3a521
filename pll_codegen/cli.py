"""Command line: ``pll-codegen <command>``.

Errors in the configuration, a scenario or an argument end the program with
exit status 2 and one line on stderr that names the field, the value and the
reason.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from pathlib import Path

from . import __version__
from .config import ConfigError, config_to_toml, load_config, scaled_gains, with_overrides

__all__ = ["main", "build_parser"]

PLL_FAMILIES = ("adaptive", "conventional", "srf", "ddsrf", "dsogi")

DESCRIPTION = ("Code generator for an adaptive PLL on a grid-following converter: a TOML configuration -> "
               "float64 model -> fixed-point model -> C for the STM32F407, with software- and "
               "processor-in-the-loop simulation. A bad configuration, scenario or argument exits with "
               "status 2 and one line naming the field, the value and the reason.")


def _cfg(args, build: bool = False) -> "Config":  # noqa: F821
    """The configuration of ``--config`` with ``--pll`` and ``--pll-gain-scale`` applied;
    ``build``: also the checks of everything that emits or runs a controller (board,
    sensors, operating point, stability of the sampled loops), all before any work."""
    cfg = load_config(args.config)
    if getattr(args, "pll", None):
        from .config import BASELINE_KINDS
        from .detectors import detector_of
        kind = args.pll if args.pll in BASELINE_KINDS else f"{args.pll}_{detector_of(cfg.pll.kind)}"
        cfg = with_overrides(cfg, pll={"kind": kind})
    bw = getattr(args, "pll_bandwidth", None)
    if bw is not None:
        try:
            cfg = with_overrides(cfg, pll={"bandwidth_hz": bw})
        except ConfigError as exc:
            raise ConfigError("--pll-bandwidth", bw, f"refused: {exc}") from None
    scale = getattr(args, "pll_gain_scale", None)
    if scale is not None:
        if not (math.isfinite(scale) and scale > 0):
            raise ConfigError("--pll-gain-scale", scale, "must be a finite number > 0")
        try:
            cfg = with_overrides(cfg, pll=scaled_gains(cfg, scale))
        except ConfigError as exc:
            raise ConfigError("--pll-gain-scale", scale, f"scaled gains refused: {exc}") from None
    if build:
        from .validate import check_buildable
        check_buildable(cfg)
    return cfg


def _tty() -> bool:
    return sys.stderr.isatty()


def _note(msg: str) -> None:
    """Progress for a person at a terminal; nothing in a CI log (stderr not a tty)."""
    if _tty():
        print(msg, file=sys.stderr, flush=True)


#: about how long the range analysis of one configuration takes (2 cores, no cache)
ANALYSIS_S = 40


def _ranges_command(cfg) -> str:
    """The command that writes the range file of ``cfg``."""
    return "pll-codegen ranges" + ("" if cfg.source == "<default>" else f" --config {cfg.source}") + " --write"


def _designs(args, cfgs: list) -> list:
    """The design of every configuration a command will run (the first is the command's
    own), made before any work from the range file; a configuration it holds no fresh
    analysis of is refused in one line saying what changed, unless ``--analyse``."""
    from . import ranges
    from .design import design_for
    from .range_file import RangesUnavailable, formats_for
    out = []
    for c in cfgs:
        try:
            formats = formats_for(c, file=getattr(args, "ranges", None), analyse=False)
        except RangesUnavailable as exc:
            if not getattr(args, "analyse", False):
                flag = "--ranges" if getattr(args, "ranges", None) else "range file"
                what = "" if c == cfgs[0] else " (derived by this command from the configuration)"
                if _flags_change_ranges(args, cfgs[0]):
                    todo = ("--pll-gain-scale changes the configuration the file was written for: pass --analyse "
                            "to run the analysis now, or put the gains in a configuration file and run "
                            "`pll-codegen ranges --config F --write`")
                else:
                    todo = (f"`{_ranges_command(cfgs[0])}` writes it (about {ANALYSIS_S} s a configuration), or "
                            "pass --analyse to run the analysis now")
                raise ConfigError(flag, exc.value, f"{exc.reason}{what}; {todo}") from None
            if not ranges.cache_path(c).is_file():
                _note(f"computing the signal ranges for this configuration (about {ANALYSIS_S} s, cached "
                      "afterwards; `pll-codegen ranges --write` keeps them in the range file)...")
            formats = ranges.analyse(c)
        try:
            out.append(design_for(c, formats))
        except ConfigError:
            raise
        except ValueError as exc:       # the constant packer: a format too narrow for a constant
            raise ConfigError("--config", c.source, f"no fixed-point build of this configuration: {exc}") from None
    return out


def _flags_change_ranges(args, cfg) -> bool:
    """Whether the command's flags (``--pll-gain-scale``) changed what the range analysis of the
    configuration file depends on (``--pll`` does not: the observer is analysed for either PLL)."""
    from .ranges import relevant_config
    if getattr(args, "pll_gain_scale", None) is None:
        return False
    try:
        return relevant_config(load_config(args.config)) != relevant_config(cfg)
    except ConfigError:                 # pragma: no cover - it was read a moment ago
        return True


def _design(args, cfg):
    return _designs(args, [cfg])[0]


def _unique(named: list) -> list:
    """``[(name, cfg)]`` without the configurations whose analysis another one's is."""
    from .ranges import relevant_config
    out, seen = [], []
    for name, c in named:
        rel = relevant_config(c)
        if rel not in seen:
            seen.append(rel)
            out.append((name, c))
    return out


def _variants(cfg) -> list:
    """``[(name, cfg)]``: the configuration and those its commands derive from it (the
    envelope's grid strengths, the battery's cases that change the configuration and its adaptive PLL at
    the common bandwidth)."""
    from .battery import derived_configs as battery_configs
    from .envelope import derived_configs as envelope_configs
    from .range_file import BASE_NAME
    return _unique([(BASE_NAME, cfg), *envelope_configs(cfg), *battery_configs(cfg)])


def _writable_dir(value, flag: str) -> Path:
    """``value`` as an output folder that exists or can be created, checked before any work."""
    s = str(value)
    if "\x00" in s:
        raise ConfigError(flag, s, "contains a NUL byte")
    p = Path(s)
    if p.exists() and not p.is_dir():
        raise ConfigError(flag, s, "exists and is not a folder")
    anc = p
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise ConfigError(flag, s, f"{anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ConfigError(flag, s, f"{anc} is not writable")
    try:                                  # the surest test (root passes os.access everywhere, /proc)
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(flag, s, f"cannot create the folder: {exc.strerror or exc}") from None
    return p


def _writable_file(value, flag: str) -> Path:
    """``value`` as an output file whose folder exists or can be created."""
    s = str(value)
    if "\x00" in s:
        raise ConfigError(flag, s, "contains a NUL byte")
    p = Path(s)
    if p.is_dir():
        raise ConfigError(flag, s, "is a folder, not a file")
    _writable_dir(p.parent, flag)
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(flag, s, "is not writable")
    return p


def _need_pil(flag: str, value: str) -> None:
    from host_sim.pil import pil_missing
    missing = pil_missing()
    if missing:
        raise ConfigError(flag, value, missing)


def cmd_config_show(args) -> int:
    from .config import grid_code_values
    cfg = _cfg(args)
    sys.stdout.write(config_to_toml(cfg))
    gc = grid_code_values(cfg)
    f0, vg = cfg.grid.f_hz, cfg.grid.vg_v
    print(f"\n# the effective interface protection (protection.preset = {cfg.protection.preset!r}):")
    for st in ("ov1", "ov2", "uv1", "uv2"):
        print(f"#   {st}: |v_pcc| {'>' if st[0] == 'o' else '<'} {gc[st + '_pu']:.3f} pu "
              f"({gc[st + '_pu'] * vg:.1f} V) for {gc[st + '_s']:g} s")
    for st in ("of1", "of2", "uf1", "uf2"):
        f = f0 + gc[st + "_hz"] if st[0] == "o" else f0 - gc[st + "_hz"]
        print(f"#   {st}: f {'>' if st[0] == 'o' else '<'} {f:.3f} Hz for {gc[st + '_s']:g} s")
    print(f"#   rocof: |df/dt| > {gc['rocof_hz_s']:g} Hz/s for {gc['rocof_s']:g} s")
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import builtin_names, load_scenario
    for name in builtin_names():
        s = load_scenario(name)
        print(f"{name:16s} {s.duration:5.2f} s  {s.description}")
    return 0


def cmd_stability(args) -> int:
    from .stability import current_stable_range, stability_report
    cfg = _cfg(args)
    for rep in stability_report(cfg):
        verdict = "stable" if rep.stable else "UNSTABLE"
        gains = ", ".join(f"{k} = {v:g}" for k, v in rep.gains.items())
        print(f"{rep.name}: spectral radius {rep.radius:.6f} ({verdict}; {gains})")
    rng = current_stable_range(cfg)
    if rng:
        print(f"current loop stable for Kp in [{rng[0]:.3g}, {rng[1]:.3g}] V/A with Ki = 40 Kp")
    return 0


def run_one(cfg, scenario: str, controller: str, out: Path, decimate: int = 1, plots: bool = True,
            quiet: bool = False, design=None) -> dict:
    """Run one scenario and write metrics.json, waveforms.csv and plots into ``out``
    (``design``: that of ``cfg``, for an integer controller)."""
    from host_sim.metrics import compute_metrics, write_metrics, write_waveforms
    from host_sim.runner import run_scenario, terminal_progress
    from .scenario import load_scenario
    from .stability import check_gains
    scn = load_scenario(scenario)
    check_gains(cfg)
    _writable_dir(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    label = f"{scn.name} ({cfg.pll.kind}, {controller})"
    progress = None if quiet else terminal_progress(label)
    res = run_scenario(cfg, scn, controller, progress=progress, design=design)
    metrics = compute_metrics(res)
    write_metrics(metrics, out / "metrics.json")
    write_waveforms(res, out / "waveforms.csv", decimate)
    if plots:
        from host_sim.plots import plot_run
        plot_run(res, out)
    return metrics


def cmd_sim(args) -> int:
    from .scenario import load_scenario
    if args.decimate < 1:
        raise ConfigError("--decimate", args.decimate, "must be >= 1")
    cfg = _cfg(args, build=True)
    load_scenario(args.scenario)
    if args.controller in ("pil", "pil-isr"):
        _need_pil("--controller", args.controller)
    out = Path(args.out) if args.out else Path("out") / "sim" / f"{Path(args.scenario).stem}_{cfg.pll.kind}_{args.controller}"
    _writable_dir(out, "--out")
    design = _design(args, cfg) if args.controller != "float" else None
    m = run_one(cfg, args.scenario, args.controller, out, args.decimate, not args.no_plots, design=design)
    _print_metrics(m)
    print(f"wrote {out}/metrics.json, waveforms.csv" + ("" if args.no_plots else ", *.png"))
    return 0


def _fmt(x, unit="", nd=4):
    return "-" if x is None else f"{x:.{nd}g}{unit}"


def _event_value(v) -> str:
    """An event's value for the console: a number, a channel, (channel, value), harmonics."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        if isinstance(v, (tuple, list)):
            return "(" + ", ".join(_event_value(x) for x in v) + ")"
        return str(v)
    return f"{v:g}"


def _print_metrics(m: dict) -> None:
    print(f"{m['scenario']}: pll {m['pll']}, controller {m['controller']}, {m['duration_s']} s simulated "
          f"in {m['wall_s']} s (x{m['real_time_factor']} real time), tripped: {m['tripped']}"
          + (f" at {m['trip_t_s']} s ({', '.join(m['faults'])})" if m["tripped"] else ""))
    for ev in m["events"]:
        val = f" = {_event_value(ev['value'])}" if "value" in ev else ""
        print(f"  t = {ev['t_s']:g} s {ev['kind']}{val}: phase settles in {_fmt(ev['phase_settle_s'], ' s')}, "
              f"current in {_fmt(ev['current_settle_s'], ' s')}")
    f = m["final"]
    print(f"  final: phi err {f['phi_err_deg']:.4f} deg, f_hat {f['f_hat_hz']:.4f} Hz (true {f['f_true_hz']:g}), "
          f"Vg_hat {f['vg_hat_v']:.3f} V (true {f['vg_true_v']:g}), current err {f['i_err_pct']:.3f} %")


def cmd_generate(args) -> int:
    from .emit import generate
    from .sensors import format_sensor_report, hardware_trip, sensor_report, software_trip
    cfg = _cfg(args, build=True)
    out = _writable_dir(args.out if args.out else Path("firmware_stm32f407") / "generated", "--out")
    paths = generate(cfg, out, _design(args, cfg).params)
    for p in paths:
        print(f"wrote {p}")
    print(format_sensor_report(sensor_report(cfg), hardware_trip(cfg), software_trip(cfg)))
    return 0


def cmd_ranges(args) -> int:
    from . import ranges
    from .range_file import RangeFile, RangesUnavailable, default_path, write_range_file
    from .ranges import format_table
    if args.write and args.check:
        raise ConfigError("--check", True, "checks the range file without writing it: not with --write")
    cfg = _cfg(args)
    path = Path(args.ranges) if args.ranges else default_path(cfg)
    if args.check:
        return _check_ranges(cfg, path)
    if args.write:
        _writable_file(path, "--ranges")
        named = _variants(cfg)
        formats = _analyse_all(args, cfg, [c for _, c in named])
        write_range_file(path, cfg, [(n, c, f) for (n, c), f in zip(named, formats)])
        print(format_table(formats[0]))
        print(f"wrote {path}: the formats of this configuration and of {len(named) - 1} it derives "
              f"({', '.join(n for n, _ in named[1:])})")
        return 0
    problem = None
    if not args.no_cache and path is not None and path.is_file():
        try:
            print(format_table(RangeFile.load(path).formats(cfg)))
            print(f"(from the range file {path})")
            return 0
        except RangesUnavailable as exc:
            problem = exc.reason
    if not ranges.cache_path(cfg).is_file() or args.no_cache:
        _note(f"computing the signal ranges for this configuration (about {ANALYSIS_S} s"
              + (")..." if args.no_cache else ", cached afterwards)..."))
    print(format_table(ranges.analyse(cfg, use_cache=not args.no_cache)))
    if path is not None:
        state = problem or ("does not exist" if not path.is_file() else "not read (--no-cache)")
        print(f"(the range file {path} {state}; `{_ranges_command(cfg)}` writes it)")
    return 0


def _analyse_all(args, cfg, cfgs: list) -> list:
    """The formats of every configuration of ``cfgs``, analysed in parallel (the disk cache
    first, unless ``--no-cache``)."""
    from . import ranges
    from .sweep import TaskError, default_workers, run_tasks
    workers = args.workers if args.workers is not None else default_workers()
    todo = sum(1 for c in cfgs if args.no_cache or not ranges.cache_path(c).is_file())
    if todo:
        _note(f"range analysis of {todo} configuration{'s' * (todo > 1)} (about {ANALYSIS_S} s each, "
              f"{min(workers, todo)} at a time)...")
    res = run_tasks(ranges.analyse, [(c, not args.no_cache) for c in cfgs], workers=workers)
    for r in res:
        if isinstance(r, TaskError):
            raise ConfigError("--config", cfg.source, f"the range analysis failed: {r}")
    return res


def _check_ranges(cfg, path) -> int:
    """``ranges --check``: 0 when the range file is fresh for the configuration and those its
    commands derive; else 1 and what changed (nothing is simulated)."""
    from .range_file import RangeFile, RangesUnavailable
    if path is None or not path.is_file():
        print(f"{path}: does not exist; `{_ranges_command(cfg)}` writes it")
        return 1
    rf = RangeFile.load(path)
    stale = []
    for name, c in _variants(cfg):
        try:
            rf.formats(c)
        except RangesUnavailable as exc:
            stale.append((name, exc))
    if not stale:
        print(f"{path}: fresh ({len(rf.entries)} configurations)")
        return 0
    for name, exc in stale:
        print(f"{path}: {name}: {exc.reason}")
    print(f"`{_ranges_command(cfg)}` writes it again")
    return 1


def cmd_firmware(args) -> int:
    from .firmware_build import build_firmware, check_make_path, toolchain_missing
    out = None
    if args.out:
        if "\x00" in args.out:
            raise ConfigError("--out", args.out, "contains a NUL byte")
        out = check_make_path(Path(args.out).resolve())
    cfg = _cfg(args, build=True)
    if toolchain_missing():
        raise ConfigError("toolchain", "arm-none-eabi-gcc", toolchain_missing())
    if out is not None:
        _writable_dir(out, "--out")
    design = _design(args, cfg)
    _note("building the firmware (arm-none-eabi-gcc)...")
    b = build_firmware(cfg, out, params=design.params)
    size = [ln for ln in b.log.splitlines() if "firmware.elf" in ln and ln.strip()[:1].isdigit()]
    print("\n".join(size))
    print(f"wrote {b.elf}, {b.bin}, {b.hex}, {b.map}")
    return 0


def cmd_battery(args) -> int:
    from .battery import CASES, battery_markdown, battery_plls, case_configs, run_battery, write_battery
    cfg = _cfg(args, build=True)
    _writable_dir(args.out, "--out")
    cases = CASES if not args.case else tuple(c for c in CASES if c.name in args.case)
    unknown = set(args.case or ()) - {c.name for c in CASES}
    if unknown:
        raise ConfigError("--case", sorted(unknown)[0], "unknown case (expected one of "
                          + ", ".join(c.name for c in CASES) + ")")
    tty = _tty()
    plls = battery_plls(cfg)
    total = len(plls) * len(cases)
    done = []
    if args.controller in ("fixed", "sil"):
        _designs(args, [cfg, *case_configs(cfg, cases)])
    _note(f"running {total} battery runs (about 2.5 s each with sil)...")

    def progress(row):
        done.append(row)
        if tty:
            sys.stderr.write(f"\r[{len(done):3d}/{total}] {row['case']:32s} {row['label']:26s}")
            sys.stderr.flush()
    rows = run_battery(cfg, args.controller, kinds=plls, cases=cases, progress=progress)
    if tty:
        sys.stderr.write("\n")
    md, js = write_battery(rows, Path(args.out))
    sys.stdout.write(battery_markdown(rows))
    print(f"wrote {md}, {js}")
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench
    cfg = _cfg(args, build=True)
    out = _writable_file(args.out, "--out") if args.out else None
    if args.protection:
        return _bench_protection(args, cfg, out)
    _need_pil("bench", "pil")
    _design(args, cfg)
    run_bench(cfg, out, progress=_note, kinds=not args.no_kinds)
    return 0


def _bench_protection(args, cfg, out) -> int:
    """``bench --protection``: the measured trip time of each grid-code stage (SIL)."""
    from host_sim.synthetic import trip_markdown, trip_table
    if not args.protection_max_s > 0:
        raise ConfigError("--protection-max-s", args.protection_max_s, "must be a positive time [s]")
    _design(args, cfg)
    rows = trip_table(cfg, max_clear_s=args.protection_max_s, progress=_note)
    sys.stdout.write(trip_markdown(rows))
    if out is not None:
        out.write_text(json.dumps({"protection": rows}, indent=1) + "\n")
        print(f"wrote {out}")
    bad = [r for r in rows if r["fault"] is not None and (r["fault"] != [r["expected"]] or r["trip_s"] is None
                                                          or r["trip_s"] > r["allowed_s"])]
    if bad:
        _note("bench --protection: " + ", ".join(f"{r['preset']} {r['stage']}" for r in bad)
              + " did not trip as expected within the clearing time")
        return 1
    return 0


def cmd_report(args) -> int:
    from .report import build_report
    ctls = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    for c in ctls:
        if c not in ("float", "fixed", "sil", "pil"):
            raise ConfigError("--controllers", c, "must be float, fixed, sil or pil")
    if not ctls:
        raise ConfigError("--controllers", args.controllers, "names no controller")
    cfg = _cfg(args, build=True)
    if "pil" in ctls:
        _need_pil("--controllers", "pil")
    _writable_dir(args.out, "--out")
    _designs(args, _report_configs(cfg, not args.no_battery, not args.no_envelope))
    r = build_report(cfg, Path(args.out), controllers=ctls, battery=not args.no_battery,
                     envelope=not args.no_envelope)
    print(f"wrote {r['markdown']} and {r['html']}")
    return 0


def _report_configs(cfg, battery: bool, envelope: bool) -> list:
    """The configurations a report runs an integer controller on (its own first)."""
    from .battery import case_configs
    from .envelope import strength_configs
    return [cfg, *(case_configs(cfg) if battery else ()),
            *(strength_configs(cfg) if envelope else ())]


def cmd_envelope(args) -> int:
    import time
    from .envelope import envelope_points, run_envelope, strength_configs, write_envelope
    cfg = _cfg(args, build=args.controller != "float")
    n = len(envelope_points(cfg, args.points))          # refuses a bad --points before any work
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "must be an integer >= 1")
    out = Path(_writable_dir(args.out, "--out"))
    if args.controller != "float":
        _designs(args, [cfg, *strength_configs(cfg)])
    tty = sys.stderr.isatty()
    if tty:
        sys.stderr.write(f"envelope: {n} points ({args.controller}); preparing the configurations"
                         + (" (a C build for each grid strength not yet built)" if args.controller == "sil" else "")
                         + "...\n")

    def progress(done, total):
        if tty:
            sys.stderr.write(f"\renvelope: {done}/{total} points")
            sys.stderr.write("\n" if done == total else "")
            sys.stderr.flush()
    t0 = time.perf_counter()
    rows = run_envelope(cfg, args.controller, args.points, args.workers, progress=progress)
    wall = time.perf_counter() - t0
    paths = write_envelope(rows, out, cfg, args.controller, wall)
    failed = [r for r in rows if not r["passed"]]
    locks = [r["lock_s"] for r in rows if r["lock_s"] is not None]
    print(f"envelope: {len(rows)} points, {len(failed)} failed, worst lock "
          f"{max(locks) if locks else float('nan'):.4f} s, {wall:.1f} s wall")
    for r in failed:
        print(f"  FAILED {r['name']}: {r['why']}")
    print("wrote " + ", ".join(str(p) for p in paths))
    return 1 if failed else 0


def cmd_demo(args) -> int:
    from .summary import DEMO_RUNS, write_summary
    from .firmware_build import build_firmware, toolchain_missing
    base = _cfg(args, build=True)
    out = _writable_dir(args.out, "--out")
    runs = [with_overrides(base, pll={"kind": run["kind"], **scaled_gains(base, run["gain_scale"])})
            for run in DEMO_RUNS]
    _designs(args, [base, *(c for c, run in zip(runs, DEMO_RUNS) if run["controller"] != "float"),
                    *(_report_configs(base, True, True)[1:] if not args.no_report else ())])
    out.mkdir(parents=True, exist_ok=True)
    firmware = None
    if toolchain_missing():
        print(f"firmware not built: {toolchain_missing()}")
    else:
        firmware = build_firmware(base, out / "firmware")
        print(f"wrote {firmware.generated}/ and {firmware.elf}")
    results = []
    for run, cfg in zip(DEMO_RUNS, runs):
        d = out / run["dir"]
        m = run_one(cfg, run["scenario"], run["controller"], d, plots=True)
        _print_metrics(m)
        results.append((run, m))
    path = write_summary(base, results, out, firmware)
    print(f"wrote {path}")
    if not args.no_report:
        from .report import build_report
        from host_sim.pil import pil_missing
        pil = firmware is not None and pil_missing() is None
        if firmware is not None and not pil:
            print(f"report without the PIL: {pil_missing()}")
        ctls = ("float", "fixed", "sil") + (("pil",) if pil else ())
        r = build_report(base, out / "report", controllers=ctls)
        print(f"wrote {r['markdown']} and {r['html']}")
    return 0


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every flag's default; a default of None or False is said in the help text itself."""

    def _get_help_string(self, action):
        if action.default in (None, False) or action.default is argparse.SUPPRESS:
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse with the program's own error format: one line, exit status 2."""

    def error(self, message):
        if not message.isprintable():          # an argument with a newline stays on the one line
            message = message.encode("unicode_escape").decode("ascii")
        self.exit(2, f"pll-codegen: error: {message} (see {self.prog} --help)\n")


def cmd_console(args) -> int:
    from .console import Console, run_command
    from .link import Link, LinkError
    if args.baud <= 0:
        raise ConfigError("--baud", args.baud, "must be > 0")
    if not args.timeout > 0:
        raise ConfigError("--timeout", args.timeout, "must be > 0 [s]")
    try:
        link = Link.open(args.port, args.baud, args.timeout)
    except ImportError:
        raise ConfigError("--port", args.port, "pyserial is not installed (pip install pyserial)") from None
    except (OSError, ValueError) as e:            # serial.SerialException is an OSError
        raise ConfigError("--port", args.port, f"cannot open it: {getattr(e, 'strerror', None) or e}") from None
    try:
        if not args.words:
            c = Console(link)
            c.cmdloop()
            return 1 if c.failures else 0
        try:
            run_command(link, args.words)
        except LinkError as e:
            print(f"pll-codegen: {e}", file=sys.stderr)
            return 1
        except ValueError as e:
            raise ConfigError(args.words[0], " ".join(args.words[1:]), str(e)) from None
        return 0
    finally:
        link.port.close()


def cmd_emulate(args) -> int:
    import dataclasses
    import time
    from host_sim.emulate import Emulation
    from .scenario import load_scenario
    cfg = _cfg(args, build=True)
    _need_pil("--link", args.link)
    scn = load_scenario(args.scenario)
    if args.seconds is not None:
        if not 0 < args.seconds <= 3600:
            raise ConfigError("--seconds", args.seconds, "must be in (0, 3600] [s] of emulated time")
        scn = dataclasses.replace(scn, duration=args.seconds, events=tuple(e for e in scn.events
                                                                           if e.t <= args.seconds))
    _design(args, cfg)
    emu = Emulation(cfg, scn, pty=True, pin_enable=args.pin_enable, realtime=not args.fast)
    print(f"link: {emu.pty_name}", flush=True)
    print(f"emulating {scn.name} for {scn.duration:g} s of target time ({cfg.board.link_usart} at "
          f"{cfg.board.link_baud} baud; the enable pin {'follows the scenario' if args.pin_enable else 'open'}); "
          "Ctrl-C stops", flush=True)
    emu.start()
    try:
        while emu.running():
            time.sleep(0.2)
    except KeyboardInterrupt:
        emu.stop()
        print(f"stopped at {emu.t:.3f} s", flush=True)
        return 130
    emu.join()
    print(f"the scenario ended at {emu.t:.3f} s", flush=True)
    return 0


def cmd_sweep(args) -> int:
    from .sweep_spec import builtin_specs, load_spec, with_runs
    if args.list:
        for name in builtin_specs():
            sp = load_spec(name)
            print(f"{name:<12} {sp.runs} runs ({sp.sampling}), {len(sp.parameters)} parameters, "
                  f"{sp.scenario_ref}: {sp.description}")
        return 0
    if args.spec is None:
        raise ConfigError("SPEC", None, "missing: a sweep file or a built-in name (see `pll-codegen sweep --list`)")
    spec = load_spec(args.spec)
    if args.runs is not None:
        spec = with_runs(spec, args.runs)
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "must be >= 1")
    if args.scheduler is not None and not re.fullmatch(r"(tcp|tls|inproc|ws|wss)://[^\s]+", args.scheduler):
        raise ConfigError("--scheduler", args.scheduler, "must be a scheduler address such as tcp://host:8786")
    out = Path(args.out) if args.out else Path("out") / "sweep" / spec.name
    _writable_dir(out, "--out")
    analyse = False
    if args.controller != "float":
        cfg, _ = spec.apply({p.path: p.base if p.base is not None else p.value(0.5) for p in spec.parameters})
        _design(args, cfg)                       # the base point's range file, before any work
        if any(p.target == "config" for p in spec.parameters):
            if not args.analyse:
                raise ConfigError("--controller", args.controller, "the sweep varies configuration fields, whose "
                                  "points need a range analysis each (about 40 s, cached): add --analyse, or "
                                  "sweep them with --controller float")
            analyse = True
    from .sweep_report import write_summary
    from .sweep_run import run_sweep
    res = run_sweep(spec, out, controller=args.controller, scheduler=args.scheduler, workers=args.workers,
                    resume=args.resume, analyse=analyse)
    path = write_summary(spec, res.rows, out, args.controller, res.wall_s, args.workers)
    n = len(res.rows)
    k = sum(1 for r in res.rows if r["pass"] in (True, "True"))
    print(f"{n} runs ({res.new} now, {res.skipped} from before): {k} pass ({100 * k / max(n, 1):.1f} %), "
          f"{sum(1 for r in res.rows if r['error'])} errors, {res.wall_s:.1f} s")
    print(f"wrote {out}/results.parquet, results.csv, {path.name}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    fmt = _HelpFormatter
    p = _Parser(prog="pll-codegen", description=DESCRIPTION, formatter_class=fmt)
    p.add_argument("--version", action="version", version=f"pll-codegen {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser,
                           help="one of the commands below; `pll-codegen COMMAND --help` for its flags")

    def cmd(name, help_text, func):
        sp = sub.add_parser(name, help=help_text, description=help_text, formatter_class=fmt)
        sp.set_defaults(func=func)
        return sp

    def add_config(sp):
        sp.add_argument("--config", metavar="F", default=None,
                        help="converter TOML merged onto the embedded default (default: "
                             "the embedded one, the paper's converter; see `pll-codegen config show`)")

    def add_ranges(sp):
        sp.add_argument("--ranges", metavar="FILE", default=None,
                        help="the range file, the Q formats of the range analysis (default: F.ranges.toml beside "
                             "--config F.toml; for the embedded default configuration, the one shipped with it)")
        sp.add_argument("--analyse", action="store_true",
                        help="when the range file holds no fresh analysis of a configuration, run it now (about "
                             f"{ANALYSIS_S} s, cached in ~/.cache/pll-codegen) instead of refusing")

    def add_pll(sp):
        sp.add_argument("--pll", choices=PLL_FAMILIES, default=None,
                        help="PLL family: adaptive or conventional (the detector, ATAN or SRF, stays the config's), or a "
                             "baseline on the PCC voltage, srf, ddsrf or dsogi, which takes its gains from "
                             "pll.bandwidth_hz (default: pll.kind)")
        sp.add_argument("--pll-gain-scale", type=float, metavar="X", default=None,
                        help="multiply the PLL's gains (pll.kp and pll.ki, or those of pll.bandwidth_hz) by X > 0 "
                             "(default: the configured gains)")
        sp.add_argument("--pll-bandwidth", type=float, metavar="HZ", default=None,
                        help="set pll.bandwidth_hz: the PI of every kind from this closed-loop bandwidth (the "
                             "baselines srf, ddsrf, dsogi need one; `stability` names the largest stable)")

    c = sub.add_parser("config", help="configuration commands (config show)",
                       description="configuration commands", formatter_class=fmt)
    csub = c.add_subparsers(dest="config_command", required=True, metavar="show", parser_class=_Parser,
                            help="show: the effective configuration")
    cs = csub.add_parser("show", help="print the effective configuration, every field with unit and meaning",
                         description="print the effective configuration as TOML, every field with unit "
                                     "and meaning", formatter_class=fmt)
    add_config(cs)
    cs.set_defaults(func=cmd_config_show)

    cmd("scenarios", "list the built-in scenarios with duration and description", cmd_scenarios)

    st = cmd("stability", "spectral radius of every sampled loop for the configured gains, and the "
             "current loop's stable range", cmd_stability)
    add_config(st)
    add_pll(st)

    sm = cmd("sim", "run a scenario in closed loop; write metrics.json, waveforms.csv and plots", cmd_sim)
    sm.add_argument("--scenario", required=True, metavar="S",
                    help="built-in name (see `pll-codegen scenarios`) or path of a scenario TOML (required)")
    add_config(sm)
    sm.add_argument("--controller", default="float", choices=("float", "fixed", "sil", "pil", "pil-isr"),
                    help="float: float64 reference; fixed: Python integer model; sil: the generated C on the "
                         "host; pil: the firmware's ctrl_step on an emulated Cortex-M4; pil-isr: its control ISR")
    add_pll(sm)
    add_ranges(sm)
    sm.add_argument("--out", metavar="DIR", default=None,
                    help="output folder (default: out/sim/<scenario>_<pll>_<controller>)")
    sm.add_argument("--decimate", type=int, default=1, metavar="N", help="write every N-th row of waveforms.csv")
    sm.add_argument("--no-plots", action="store_true", help="skip the PNG plots")

    g = cmd("generate", "write the generated C sources (controller, parameters, board) after the checks "
            "of the board, the sensors and the loops' stability", cmd_generate)
    add_config(g)
    add_ranges(g)
    g.add_argument("--out", metavar="DIR", default=None,
                   help="output folder (default: firmware_stm32f407/generated)")

    r = cmd("ranges", "range analysis: the Q format of every signal group, from the range file when it is "
            "fresh, else simulated; --write keeps it in the range file, --check checks the file", cmd_ranges)
    add_config(r)
    r.add_argument("--no-cache", action="store_true", help="simulate again instead of using the range file "
                   "or the cache")
    r.add_argument("--ranges", metavar="FILE", default=None,
                   help="the range file (default: F.ranges.toml beside --config F.toml; for the embedded default "
                        "configuration, the one shipped with it)")
    r.add_argument("--write", action="store_true",
                   help="analyse the configuration and those its commands derive from it (the envelope's grid "
                        "strengths, the battery's cases that change it) and write the range file")
    r.add_argument("--check", action="store_true",
                   help="exit 0 when the range file is fresh for the configuration and those it derives, 1 (saying "
                        "what changed) when not; nothing is simulated")
    r.add_argument("--workers", type=int, default=None, metavar="N",
                   help="with --write: analyses run at once (default: one per core)")

    fw = cmd("firmware", "generate and build the firmware image with arm-none-eabi-gcc (ELF, BIN, HEX, map)",
             cmd_firmware)
    add_config(fw)
    add_ranges(fw)
    fw.add_argument("--out", metavar="DIR", default=None,
                    help="build folder; letters, digits and . _ - + / only, as make takes it literally "
                         "(default: a cache folder per configuration under ~/.cache/pll-codegen/firmware)")

    b = cmd("battery", "robustness battery: disturbances, faults, sensor errors; the adaptive PLL against "
            "the SRF, DDSRF and DSOGI baselines at one bandwidth (pll.bandwidth_hz, or the largest the "
            "stability check allows them over a margin of 1.5) and the paper's conventional PLL", cmd_battery)
    add_config(b)
    add_ranges(b)
    b.add_argument("--controller", default="sil", choices=("float", "fixed", "sil"),
                   help="which controller runs the cases (sil: the generated C)")
    b.add_argument("--case", action="append", metavar="NAME", default=None,
                   help="run only this case (repeatable, default: every case)")
    b.add_argument("--out", default="out/battery", metavar="DIR", help="folder for battery.md and battery.json")

    be = cmd("bench", "ISR cost in PIL, memory, and the real-time factor of every controller", cmd_bench)
    add_config(be)
    add_ranges(be)
    be.add_argument("--out", metavar="FILE", default=None, help="also write the figures as JSON to FILE")
    be.add_argument("--no-kinds", action="store_true",
                    help="leave out the ISR's cost with every other PLL kind (conventional, SRF, DDSRF, DSOGI: "
                         "one firmware build and a 0.3 s PIL run each, about a minute)")
    be.add_argument("--protection", action="store_true",
                    help="instead: the measured trip time of every grid-code stage and ROCOF, for the "
                         "configured values and each preset (SIL on a synthetic grid)")
    be.add_argument("--protection-max-s", type=float, default=400.0, metavar="S",
                    help="with --protection: skip stages that clear slower than this [s] (default 400)")

    rp = cmd("report", "the report: stability, formats, sensors, ISR cost, scenarios, battery "
             "(report.md, report.html)", cmd_report)
    add_config(rp)
    add_ranges(rp)
    rp.add_argument("--out", default="out/report", metavar="DIR", help="folder of the report and its runs")
    rp.add_argument("--controllers", default="float,fixed,sil,pil", metavar="LIST",
                    help="which controllers run the paper's scenarios (comma-separated: float, fixed, sil, pil)")
    rp.add_argument("--no-battery", action="store_true", help="leave the robustness battery out")
    rp.add_argument("--no-envelope", action="store_true", help="leave the operating envelope out")

    en = cmd("envelope", "cold starts, ramps and a trip over the grid's operating envelope; exit 1 when a "
             "point fails (envelope.json, .csv, .md, .png)", cmd_envelope)
    add_config(en)
    add_ranges(en)
    en.add_argument("--controller", default="sil", choices=("float", "fixed", "sil"),
                    help="which controller runs the points (sil: the generated C)")
    en.add_argument("--points", type=int, default=3, metavar="N",
                    help="values per axis of frequency and amplitude (3: min, nominal, max)")
    en.add_argument("--workers", type=int, default=None, metavar="N",
                    help="worker processes (default: one per core)")
    en.add_argument("--out", default="out/envelope", metavar="DIR", help="folder for envelope.json/.csv/.md/.png")

    co = cmd("console", "the operator link: info, status, enable, disable, set-power W [--q VAR] [--ramp W/S], "
             "ack, stream --seconds S --out FILE.csv; alone: an interactive session", cmd_console)
    co.add_argument("--port", required=True, metavar="PORT",
                    help="the serial device: a USB-serial adapter (/dev/ttyUSB0) or `emulate --link pty`'s /dev/pts/N")
    co.add_argument("--baud", type=int, default=921600, metavar="B", help="rate (default 921600, board.link_baud)")
    co.add_argument("--timeout", type=float, default=2.0, metavar="S",
                    help="seconds to wait for each answer (default 2)")
    co.add_argument("words", nargs=argparse.REMAINDER, metavar="COMMAND",
                    help="the command and its arguments (none: the interactive session)")

    em = cmd("emulate", "run the firmware image in PIL at ISR level (reset vector, main loop, interrupts) "
             "against the plant, its operator link on a pseudo-terminal", cmd_emulate)
    add_config(em)
    add_ranges(em)
    em.add_argument("--scenario", default="paper_p_step", metavar="S",
                    help="the grid and its events (built-in name or TOML; its p_ref events are the operator's: "
                         "not applied; default paper_p_step)")
    em.add_argument("--link", default="pty", choices=("pty",), help="where the USART goes (pty: a pseudo-terminal)")
    em.add_argument("--seconds", type=float, default=None, metavar="S",
                    help="emulated time to run (default: the scenario's duration)")
    em.add_argument("--pin-enable", action="store_true",
                    help="drive the enable pin as the scenario says (default: open, the link enables)")
    em.add_argument("--fast", action="store_true",
                    help="run as fast as the host can, even ahead of the wall clock (default: never ahead)")

    sw = cmd("sweep", "Monte Carlo, Latin-hypercube or grid sweeps of a spec on Dask: results.parquet/.csv, "
             "summary.md with the pass rate, the worst runs, the sensitivities and plots", cmd_sweep)
    sw.add_argument("spec", nargs="?", default=None, metavar="SPEC",
                    help="a sweep TOML file or a built-in name (--list)")
    sw.add_argument("--list", action="store_true", help="list the built-in sweeps and exit")
    sw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                    help="a running Dask scheduler (tcp://host:8786); default: a LocalCluster of --workers")
    sw.add_argument("--workers", type=int, default=None, metavar="N",
                    help="LocalCluster worker processes (default: one per core)")
    sw.add_argument("--controller", default="sil", choices=("float", "fixed", "sil"),
                    help="which controller runs the points (default sil: the generated C)")
    sw.add_argument("--runs", type=int, default=None, metavar="N", help="instead of the spec's runs (not for grids)")
    sw.add_argument("--out", metavar="DIR", default=None, help="output folder (default out/sweep/<name>)")
    sw.add_argument("--resume", action="store_true",
                    help="keep the runs already in DIR/results.csv (same spec and seed) and run the rest")
    add_ranges(sw)

    d = cmd("demo", "what `make demo` runs: firmware, the paper's scenarios with both PLLs, summary and report",
            cmd_demo)
    add_config(d)
    add_ranges(d)
    d.add_argument("--out", default="out", metavar="DIR", help="folder for summary.md, the runs and the report")
    d.add_argument("--no-report", action="store_true", help="skip the report (DIR/report/)")
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:            # --help, --version, or a usage error (one line, status 2)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"pll-codegen: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:              # output piped into head and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("pll-codegen: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
