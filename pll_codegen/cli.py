"""Command line: ``pll-codegen <command>``.

Errors in the configuration, a scenario or an argument end the program with
exit status 2 and one line on stderr that names the field, the value and the
reason.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import __version__
from .config import ConfigError, config_to_toml, load_config, with_overrides

__all__ = ["main"]

PLL_FAMILIES = ("adaptive", "conventional")


def _cfg(args) -> "Config":  # noqa: F821
    cfg = load_config(args.config)
    if getattr(args, "pll", None):
        detector = cfg.pll.kind.split("_", 1)[1]
        cfg = with_overrides(cfg, pll={"kind": f"{args.pll}_{detector}"})
    scale = getattr(args, "pll_gain_scale", None)
    if scale is not None:
        if not scale > 0:
            raise ConfigError("--pll-gain-scale", scale, "must be > 0")
        cfg = with_overrides(cfg, pll={"kp": cfg.pll.kp * scale, "ki": cfg.pll.ki * scale})
    return cfg


def cmd_config_show(args) -> int:
    sys.stdout.write(config_to_toml(_cfg(args)))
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
            quiet: bool = False) -> dict:
    """Run one scenario and write metrics.json, waveforms.csv and plots into ``out``."""
    from host_sim.metrics import compute_metrics, write_metrics, write_waveforms
    from host_sim.runner import run_scenario, terminal_progress
    from .scenario import load_scenario
    from .stability import check_gains
    scn = load_scenario(scenario)
    check_gains(cfg)
    out.mkdir(parents=True, exist_ok=True)
    label = f"{scn.name} ({cfg.pll.kind}, {controller})"
    progress = None if quiet else terminal_progress(label)
    res = run_scenario(cfg, scn, controller, progress=progress)
    metrics = compute_metrics(res)
    write_metrics(metrics, out / "metrics.json")
    write_waveforms(res, out / "waveforms.csv", decimate)
    if plots:
        from host_sim.plots import plot_run
        plot_run(res, out)
    return metrics


def cmd_sim(args) -> int:
    if args.decimate < 1:
        raise ConfigError("--decimate", args.decimate, "must be >= 1")
    cfg = _cfg(args)
    out = Path(args.out) if args.out else Path("out") / "sim" / f"{Path(args.scenario).stem}_{cfg.pll.kind}_{args.controller}"
    m = run_one(cfg, args.scenario, args.controller, out, args.decimate, not args.no_plots)
    _print_metrics(m)
    print(f"wrote {out}/metrics.json, waveforms.csv" + ("" if args.no_plots else ", *.png"))
    return 0


def _fmt(x, unit="", nd=4):
    return "-" if x is None else f"{x:.{nd}g}{unit}"


def _print_metrics(m: dict) -> None:
    print(f"{m['scenario']}: pll {m['pll']}, controller {m['controller']}, {m['duration_s']} s simulated "
          f"in {m['wall_s']} s (x{m['real_time_factor']} real time), tripped: {m['tripped']}"
          + (f" at {m['trip_t_s']} s ({', '.join(m['faults'])})" if m["tripped"] else ""))
    for ev in m["events"]:
        val = f" = {ev['value']:g}" if "value" in ev else ""
        print(f"  t = {ev['t_s']:g} s {ev['kind']}{val}: phase settles in {_fmt(ev['phase_settle_s'], ' s')}, "
              f"current in {_fmt(ev['current_settle_s'], ' s')}")
    f = m["final"]
    print(f"  final: phi err {f['phi_err_deg']:.4f} deg, f_hat {f['f_hat_hz']:.4f} Hz (true {f['f_true_hz']:g}), "
          f"Vg_hat {f['vg_hat_v']:.3f} V (true {f['vg_true_v']:g}), current err {f['i_err_pct']:.3f} %")


def cmd_generate(args) -> int:
    from .emit import generate
    from .sensors import format_sensor_report, hardware_trip, sensor_report, software_trip
    cfg = _cfg(args)
    out = Path(args.out) if args.out else Path("firmware_stm32f407") / "generated"
    paths = generate(cfg, out)
    for p in paths:
        print(f"wrote {p}")
    print(format_sensor_report(sensor_report(cfg), hardware_trip(cfg), software_trip(cfg)))
    return 0


def cmd_ranges(args) -> int:
    from .ranges import analyse, format_table
    cfg = _cfg(args)
    print(format_table(analyse(cfg, use_cache=not args.no_cache)))
    return 0


def cmd_firmware(args) -> int:
    from .firmware_build import build_firmware
    cfg = _cfg(args)
    b = build_firmware(cfg, Path(args.out) if args.out else None)
    size = [ln for ln in b.log.splitlines() if "firmware.elf" in ln and ln.strip()[:1].isdigit()]
    print("\n".join(size))
    print(f"wrote {b.elf}, {b.bin}, {b.hex}, {b.map}")
    return 0


def cmd_battery(args) -> int:
    from .battery import CASES, battery_markdown, run_battery, write_battery
    cfg = _cfg(args)
    cases = CASES if not args.case else tuple(c for c in CASES if c.name in args.case)
    unknown = set(args.case or ()) - {c.name for c in CASES}
    if unknown:
        raise ConfigError("--case", sorted(unknown)[0], "unknown case (expected one of "
                          + ", ".join(c.name for c in CASES) + ")")
    tty = sys.stderr.isatty()

    def progress(row):
        if tty:
            sys.stderr.write(f"\r{row['case']:32s} {row['pll']:18s}")
            sys.stderr.flush()
    rows = run_battery(cfg, args.controller, cases=cases, progress=progress)
    if tty:
        sys.stderr.write("\n")
    md, js = write_battery(rows, Path(args.out))
    sys.stdout.write(battery_markdown(rows))
    print(f"wrote {md}, {js}")
    return 0


def cmd_bench(args) -> int:
    from .bench import run_bench
    cfg = _cfg(args)
    run_bench(cfg, Path(args.out) if args.out else None)
    return 0


def cmd_report(args) -> int:
    from .report import build_report
    cfg = _cfg(args)
    ctls = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    for c in ctls:
        if c not in ("float", "fixed", "sil", "pil"):
            raise ConfigError("--controllers", c, "must be float, fixed, sil or pil")
    r = build_report(cfg, Path(args.out), controllers=ctls, battery=not args.no_battery,
                     envelope=not args.no_envelope)
    print(f"wrote {r['markdown']} and {r['html']}")
    return 0


def cmd_envelope(args) -> int:
    import time
    from .envelope import envelope_points, run_envelope, write_envelope
    cfg = _cfg(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "exists and is not a folder")
    n = len(envelope_points(cfg, args.points))          # refuses a bad --points before any work
    tty = sys.stderr.isatty()
    if tty:
        sys.stderr.write(f"envelope: {n} points ({args.controller}); preparing the configurations...\n")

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
    base = _cfg(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    firmware = None
    if toolchain_missing():
        print(f"firmware not built: {toolchain_missing()}")
    else:
        firmware = build_firmware(base, out / "firmware")
        print(f"wrote {firmware.generated}/ and {firmware.elf}")
    results = []
    for run in DEMO_RUNS:
        cfg = with_overrides(base, pll={"kind": run["kind"], "kp": base.pll.kp * run["gain_scale"],
                                        "ki": base.pll.ki * run["gain_scale"]})
        d = out / run["dir"]
        m = run_one(cfg, run["scenario"], run["controller"], d, plots=True)
        _print_metrics(m)
        results.append((run, m))
    path = write_summary(base, results, out, firmware)
    print(f"wrote {path}")
    if not args.no_report:
        from .report import build_report
        ctls = ("float", "fixed", "sil") + (("pil",) if firmware is not None else ())
        r = build_report(base, out / "report", controllers=ctls)
        print(f"wrote {r['markdown']} and {r['html']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pll-codegen", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"pll-codegen {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def add_config(sp):
        sp.add_argument("--config", metavar="F", help="converter TOML merged onto the embedded default")

    c = sub.add_parser("config", help="configuration commands")
    csub = c.add_subparsers(dest="config_command", required=True)
    cs = csub.add_parser("show", help="print the effective configuration")
    add_config(cs)
    cs.set_defaults(func=cmd_config_show)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.set_defaults(func=cmd_scenarios)

    st = sub.add_parser("stability", help="spectral radius of the sampled loops for the configured gains")
    add_config(st)
    st.add_argument("--pll", choices=PLL_FAMILIES)
    st.add_argument("--pll-gain-scale", type=float, metavar="X", help="scale the PLL gains by X")
    st.set_defaults(func=cmd_stability)

    sm = sub.add_parser("sim", help="run a scenario in closed loop")
    sm.add_argument("--scenario", required=True, metavar="S", help="built-in name or path of a scenario TOML")
    add_config(sm)
    sm.add_argument("--controller", default="float", choices=("float", "fixed", "sil", "pil", "pil-isr"),
                    help="float: float64 reference; fixed: Python integer model; sil: the generated C on the "
                         "host; pil: the firmware's ctrl_step on an emulated Cortex-M4; pil-isr: its control ISR")
    sm.add_argument("--pll", choices=PLL_FAMILIES, help="PLL family (the detector, ATAN or SRF, from the config)")
    sm.add_argument("--pll-gain-scale", type=float, metavar="X", help="scale the PLL gains by X")
    sm.add_argument("--out", metavar="DIR", help="output folder (default out/sim/<scenario>_<pll>_<controller>)")
    sm.add_argument("--decimate", type=int, default=1, metavar="N", help="write every N-th row of waveforms.csv")
    sm.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    sm.set_defaults(func=cmd_sim)

    g = sub.add_parser("generate", help="write the generated C sources (controller, parameters, board)")
    add_config(g)
    g.add_argument("--out", metavar="DIR", help="output folder (default firmware_stm32f407/generated)")
    g.set_defaults(func=cmd_generate)

    r = sub.add_parser("ranges", help="range analysis and Q formats of the controller's signals")
    add_config(r)
    r.add_argument("--no-cache", action="store_true", help="simulate again instead of using the cache")
    r.set_defaults(func=cmd_ranges)

    fw = sub.add_parser("firmware", help="generate and build the firmware image (arm-none-eabi-gcc)")
    add_config(fw)
    fw.add_argument("--out", metavar="DIR", help="build folder (default: a cache folder per configuration)")
    fw.set_defaults(func=cmd_firmware)

    b = sub.add_parser("battery", help="robustness battery: disturbances, faults, sensor errors")
    add_config(b)
    b.add_argument("--controller", default="sil", choices=("float", "fixed", "sil"))
    b.add_argument("--case", action="append", metavar="NAME", help="run only this case (repeatable)")
    b.add_argument("--out", default="out/battery", metavar="DIR")
    b.set_defaults(func=cmd_battery)

    be = sub.add_parser("bench", help="ISR cost in PIL, memory, and the real-time factor of every controller")
    add_config(be)
    be.add_argument("--out", metavar="FILE", help="write the figures as JSON")
    be.set_defaults(func=cmd_bench)

    rp = sub.add_parser("report", help="the report: stability, formats, sensors, ISR cost, scenarios, battery")
    add_config(rp)
    rp.add_argument("--out", default="out/report", metavar="DIR")
    rp.add_argument("--controllers", default="float,fixed,sil,pil", metavar="LIST",
                    help="which controllers run the paper's scenarios (comma-separated)")
    rp.add_argument("--no-battery", action="store_true", help="leave the robustness battery out")
    rp.add_argument("--no-envelope", action="store_true", help="leave the operating envelope out")
    rp.set_defaults(func=cmd_report)

    en = sub.add_parser("envelope", help="cold starts, ramps and a trip over the grid's operating envelope; "
                        "exit 1 when a point fails")
    add_config(en)
    en.add_argument("--controller", default="sil", choices=("float", "fixed", "sil"),
                    help="which controller runs the points (default: sil, the generated C)")
    en.add_argument("--points", type=int, default=3, metavar="N",
                    help="values per axis of frequency and amplitude (default: 3, min/nominal/max)")
    en.add_argument("--workers", type=int, default=None, metavar="N",
                    help="worker processes (default: one per core)")
    en.add_argument("--out", default="out/envelope", metavar="DIR",
                    help="output folder for envelope.json/.csv/.md/.png (default: out/envelope)")
    en.set_defaults(func=cmd_envelope)

    d = sub.add_parser("demo", help="the paper's scenarios, adaptive and conventional PLL, with a summary")
    add_config(d)
    d.add_argument("--out", default="out", metavar="DIR")
    d.add_argument("--no-report", action="store_true", help="skip the report (out/report/)")
    d.set_defaults(func=cmd_demo)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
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
