"""``pll-codegen report``: is the generated firmware fit for this converter?

One self-contained report, as Markdown with PNGs (``report.md``) and as one
HTML file with the images embedded (``report.html``), built from runs made for
it: the configuration and operating point, the discrete stability of every
loop, the Q formats and the quantisation of every constant, the sensor chains,
the ISR's cost and memory, the paper's scenarios with every controller, the
adaptive-versus-conventional comparison and the robustness battery. Each run's
``metrics.json`` is written beside the report (``runs/``), and every figure in
the tables comes from those files. The same inputs give the same bytes, apart
from the wall-time figures (real-time factors) and the PNGs' rendering.
"""
from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from .config import Config, ConfigError, scaled_gains, with_overrides
from .emit import comment_safe_name
from .provenance import config_digest

__all__ = ["SECTIONS", "build_report"]

SECTIONS = ("Configuration and operating point", "Discrete stability", "Fixed point",
            "Sensor chains", "ISR cost and memory", "Paper scenarios", "Adaptive versus conventional PLL",
            "Robustness battery", "Operating envelope")
PAPER = ("paper_p_step", "paper_f_step", "paper_vg_step")


class _Doc:
    """Blocks rendered to both Markdown and HTML."""

    def __init__(self):
        self.blocks: list[tuple] = []

    def h(self, level, text):
        self.blocks.append(("h", level, text))

    def p(self, text):
        self.blocks.append(("p", text))

    def table(self, head, rows):
        self.blocks.append(("table", head, rows))

    def img(self, path: Path, caption: str):
        self.blocks.append(("img", path, caption))

    def markdown(self, root: Path) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |")
                out.append("|" + "---|" * len(b[1]))
                out += ["| " + " | ".join(str(c) for c in r) + " |" for r in b[2]]
            else:
                out.append(f"![{b[2]}]({b[1].relative_to(root).as_posix()})")
                out.append(f"*{b[2]}*")
            out.append("")
        return "\n".join(out)

    def html(self) -> str:
        e = html.escape
        out = ["<!DOCTYPE html>", "<html><head><meta charset=\"utf-8\"><title>pll-codegen report</title>",
               "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse}"
               "td,th{border:1px solid #999;padding:2px 6px;font-size:90%}img{max-width:100%}</style>",
               "</head><body>"]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                out.append(f"<p>{e(b[1])}</p>")
            elif b[0] == "table":
                out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b[1]) + "</tr>")
                out += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in b[2]]
                out.append("</table>")
            else:
                data = base64.b64encode(b[1].read_bytes()).decode()
                out.append(f"<figure><img src=\"data:image/png;base64,{data}\" alt=\"{e(b[2])}\">"
                           f"<figcaption>{e(b[2])}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out) + "\n"


def _f(x, nd=4, unit=""):
    if x is None:
        return "never"
    if isinstance(x, float):
        return f"{x:.{nd}g}{unit}"
    return f"{x}{unit}"


def _ms(x):
    return "never" if x is None else f"{x * 1e3:.1f} ms"


def _run(cfg, scenario, controller, out_dir: Path):
    from host_sim.metrics import compute_metrics, write_metrics
    from host_sim.runner import run_scenario
    from .scenario import load_scenario
    res = run_scenario(cfg, load_scenario(scenario), controller)
    m = compute_metrics(res)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_metrics(m, out_dir / "metrics.json")
    return res, m


def _plot_compare(runs: dict, title: str, path: Path, labels: dict, by_run: bool = False) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(4, 1, figsize=(8.0, 9.0), sharex=True)
    styles = ["-", "--", ":", "-."]
    for j, (key, res) in enumerate(runs.items()):
        d = res.data
        t = d["t_s"]
        ls = "-" if by_run else styles[j % len(styles)]
        col = (lambda k: f"C{j}") if by_run else (lambda k: f"C{k}")
        lw = 1.0 if by_run else 1.5
        lab = labels[key]
        ax[0].plot(t, d["id_a"], ls, color=col(0), lw=lw, label=f"$i_d$ {lab}")
        ax[0].plot(t, d["iq_a"], ls if not by_run else "--", color=col(1), lw=lw, label=f"$i_q$ {lab}")
        ax[1].plot(t, d["phi_deg"], ls, color=col(2), lw=lw, label=rf"$\varphi$ {lab}")
        ax[2].plot(t, d["f_hat_hz"], ls, color=col(3), lw=lw, label=rf"$\hat f$ {lab}")
        ax[3].plot(t, d["vg_hat_v"], ls, color=col(4), lw=lw, label=rf"$\hat V_g$ {lab}")
        if j == 0:
            ax[0].plot(t, d["id_target_a"], color="k", lw=0.8, alpha=0.6, label="$i^*$")
            ax[0].plot(t, d["iq_target_a"], color="k", lw=0.8, alpha=0.6)
            ax[1].plot(t, d["phi_ref_deg"], color="k", lw=0.8, alpha=0.6, label=r"$\varphi^{ref}$")
            ax[2].plot(t, d["f_true_hz"], color="k", lw=0.8, alpha=0.6, label="grid")
            ax[3].plot(t, d["vg_true_v"], color="k", lw=0.8, alpha=0.6, label="grid")
    f0 = float(np.median(next(iter(runs.values())).data["f_true_hz"]))
    ax[2].set_ylim(f0 - 5, f0 + 5)
    ax[3].set_ylim(0, 500)
    ax[1].set_ylim(-60, 90)
    for a, ylab in zip(ax, ("converter current [A]", r"$\varphi$ [deg]", "frequency [Hz]", "amplitude [V]")):
        a.set_ylabel(ylab)
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=7, ncol=3)
    ax[3].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80, metadata={"Software": None})
    plt.close(fig)


def _budget_paragraph(bench: dict) -> str:
    """The ISR cost and memory judged against the configured budget (``[budget]``, the bench's
    ``budget_checks``): the verdict, then one sentence per field."""
    from .bench import budget_text
    met = bench.get("budget_met")
    head = {True: "met", False: "NOT met", None: "not judged (a figure was not measured)"}[met]
    lines = [budget_text(c) for c in bench.get("budget_checks") or []]
    return " ".join([f"Against the configured budget: {head}."] + [t[0].upper() + t[1:] + "." for t in lines])


def build_report(cfg: Config, out: Path, controllers=("float", "fixed", "sil", "pil"), battery: bool = True,
                 scenarios=PAPER, echo=print, battery_cases=None, envelope: bool = True,
                 envelope_points: int = 2) -> dict:
    """Run what the report needs and write ``report.md``, ``report.html`` and
    ``runs/*/metrics.json`` into ``out``. Returns the paths and the figures."""
    from .battery import battery_markdown, run_battery
    from .design import design_for
    from .model import modulator_reach
    from .sensors import hardware_trip, sensor_report, software_trip
    from .stability import (check_gains, conventional_pll_radius, current_loop_radius, current_stable_range,
                            pll_loop_radius, propose_current_gains)
    out = Path(out)
    (out / "fig").mkdir(parents=True, exist_ok=True)
    say = echo or (lambda *_: None)
    doc = _Doc()
    doc.h(1, "pll-codegen report")
    doc.p(f"Configuration {comment_safe_name(cfg.source)} (sha256 of the effective configuration: "
          f"{config_digest(cfg)}, as in the generated sources' banners). "
          f"Control and PWM at {cfg.converter.f_pwm_hz:g} Hz, one period of "
          "delay. Every figure below comes from runs made for this report; their metrics.json files are in runs/.")

    # 1. configuration and operating point
    doc.h(2, SECTIONS[0])
    pl, g = cfg.plant, cfg.grid
    doc.table(["quantity", "value"], [
        ["L, r", f"{pl.l_h * 1e3:g} mH, {pl.r_ohm:g} ohm"], ["C", f"{pl.c_f * 1e6:g} uF"],
        ["Lg, rg (known to the observer)", f"{pl.lg_h * 1e3:g} mH, {pl.rg_ohm:g} ohm"],
        ["grid", f"{g.vg_v:g} V phase peak, {g.f_hz:g} Hz"], ["Vdc", f"{cfg.converter.vdc_v:g} V"],
        ["PLL", f"{cfg.pll.kind}, Kp {cfg.pll_gains[0]:.4g}, Ki {cfg.pll_gains[1]:.4g}"],
        ["least squares", f"lambda {cfg.ls.lambda_rad_s:g} rad/s, alpha {cfg.ls.alpha:g}, beta {cfg.ls.beta:g}, "
                          f"M {cfg.ls.m:g}, f0 {cfg.ls.f0:g}"],
        ["current PI", f"Kp {cfg.current.kp_v_per_a:g} V/A, Ki {cfg.current.ki_v_per_as:g} V/(A s)"]])
    design = design_for(cfg)     # the caller's, or from the configuration's range file
    op = design.op
    reach = modulator_reach(cfg)
    umag = math.hypot(*op.u_dq)
    doc.table(["at P_ref", "value"], [
        ["P_ref, V_ref", f"{cfg.reference.p_ref_w:g} W, {cfg.v_ref_peak_v:.2f} V phase peak"],
        ["phi_ref", f"{op.phi_ref_deg:.2f} deg"],
        ["converter current reference i*", f"[{op.i_ref[0]:.3f}, {op.i_ref[1]:.3f}] A"],
        ["grid current", f"[{op.ig_ref[0]:.3f}, {op.ig_ref[1]:.3f}] A"],
        ["converter voltage", f"{umag:.1f} V of {reach:.1f} V reach ({cfg.converter.modulation}): "
                              f"headroom {reach / umag:.3f}"]])

    # 2. stability
    doc.h(2, SECTIONS[1])
    rows = [["current loop", f"Kp {cfg.current.kp_v_per_a:g}, Ki {cfg.current.ki_v_per_as:g}",
             f"{current_loop_radius(cfg, cfg.current.kp_v_per_a, cfg.current.ki_v_per_as):.6f}"],
            ["current loop, the paper's continuous-time gains", "Kp 1250, Ki 50000",
             f"{current_loop_radius(cfg, 1250.0, 50000.0):.4f}"],
            ["PLL, exact detector", f"Kp {cfg.pll_gains[0]:.4g}, Ki {cfg.pll_gains[1]:.4g}",
             f"{pll_loop_radius(cfg):.6f}"]]
    conv = with_overrides(cfg, pll={"kind": "conventional_atan"})
    for sc in (1.0, 0.55):
        rows.append([f"conventional ATAN-PLL, weak grid, x{sc:g} gains", "nominal / after -20 %",
                     f"{conventional_pll_radius(conv, sc):.6f} / {conventional_pll_radius(conv, sc, 0.8):.6f}"])
    doc.table(["loop", "gains", "spectral radius (< 1 stable)"], rows)
    rng = current_stable_range(cfg)
    refused = with_overrides(cfg, current={"kp_v_per_a": 1250.0, "ki_v_per_as": 50000.0})
    try:
        check_gains(refused)
        msg = "accepted"
    except ConfigError as exc:
        msg = str(exc)
    doc.p(f"The current loop is stable for Kp in [{rng[0]:.3g}, {rng[1]:.3g}] V/A (Ki = 40 Kp). What the "
          f"generator says to the paper's gains: {msg}. Proposed: {propose_current_gains(cfg)}.")

    # 3. fixed point
    doc.h(2, SECTIONS[2])
    formats = design.formats
    doc.table(["signal", "unit", "rule", "max abs seen", "bound", "format", "resolution", "headroom"],
              [[r.name, r.unit, r.rule, f"{r.seen:.4g}", f"{r.bound:.4g}", f"Q{31 - r.frac}.{r.frac}",
                f"{r.resolution:.3g}", f"{r.headroom_db:.1f} dB"] for r in formats.values()])
    params = design.params
    doc.table(["constant", "meaning", "real value", "integer", "product", "rel. quantisation error"],
              [[c.name, c.doc, f"{c.value:.8g}", c.k,
                (f"high word, << {c.m}" if c.m else "high word") if c.hi else f"int64 >> {c.n}",
                f"{c.rel_error:.2e}"] for c in params.consts.values()])

    # 4. sensors
    doc.h(2, SECTIONS[3])
    rep = sensor_report(cfg)
    doc.table(["channel", "quantity", "LSB", "zero code", "linear full scale", "headroom", "limited by"],
              [[k, r.quantity, f"{r.phys_per_lsb:.4g} {r.unit}", f"{r.code_zero:.2f}", f"{r.fs_lo:+.4g} / {r.fs_hi:+.4g} {r.unit}",
                f"{r.headroom:.3f}", r.limited_by] for k, r in rep.items()])
    hw, sw = hardware_trip(cfg), software_trip(cfg)
    doc.p(f"Hardware trip {cfg.protection.i_hw_trip_a:g} A: TLC372 references {hw.v_low_v:.4f} V and {hw.v_high_v:.4f} V. "
          f"Software trip {cfg.protection.i_trip_a:g} A: below code {sw.code_lo} or above {sw.code_hi}.")

    # 5. ISR cost
    doc.h(2, SECTIONS[4])
    bench = None
    if "pil" in controllers:
        from .bench import run_bench
        say("report: ISR cost in PIL")
        bench = run_bench(cfg, controllers=("pil",), echo=None)
        doc.table(["figure", "value"], [
            ["worst-case ISR instructions (mean)", f"{bench['isr_instructions_max']} ({bench['isr_instructions_mean']:.0f})"],
            ["estimated cycles, worst case (zero wait states)", bench["isr_cycles_est_max"]],
            ["CPU load at the PWM rate, 168 MHz", f"{bench['cpu_load_est_pct']:.1f} %"],
            ["worst-case ISR stack", f"{bench['stack_bytes_isr']} B"],
            ["flash, RAM", f"{bench['flash_bytes']} B, {bench['ram_bytes']} B"]])
        doc.p(_budget_paragraph(bench))
    else:
        doc.p("Not measured: the report was made without PIL (the configured budget: [budget] "
              f"isr_instructions_max = {cfg.budget.isr_instructions_max}, "
              f"isr_instructions_aim = {cfg.budget.isr_instructions_aim}).")

    # 6. paper scenarios
    doc.h(2, SECTIONS[5])
    runs: dict = {}
    for scn in scenarios:
        for ctl in controllers:
            say(f"report: {scn} {ctl}")
            runs[(scn, ctl)] = _run(cfg, scn, ctl, out / "runs" / f"{scn}_{ctl}")
    rows = []
    for (scn, ctl), (res, m) in runs.items():
        evs = m["events"]
        f = m["final"]
        rows.append([scn, ctl, _ms(evs[0]["phase_settle_s"]), _ms(evs[0]["current_settle_s"]),
                     _ms(evs[1]["phase_settle_s"]) if len(evs) > 1 else "-",
                     _ms(evs[1]["current_settle_s"]) if len(evs) > 1 else "-",
                     f"{f['phi_err_deg']:.4f}", f"{f['f_hat_hz'] - f['f_true_hz']:.5f}",
                     f"{(f['vg_hat_v'] / f['vg_true_v'] - 1) * 100:.4f}", "yes" if m["tripped"] else "no",
                     f"{m['real_time_factor']:g}"])
    doc.table(["scenario", "controller", "start: phase", "start: current", "event: phase", "event: current",
               "final phi err [deg]", "f_hat - f [Hz]", "Vg_hat err [%]", "tripped", "real-time factor"], rows)
    for scn in scenarios:
        ints = [c for c in ("fixed", "sil", "pil") if (scn, c) in runs]
        same = all(np.array_equal(runs[(scn, ints[0])][0].data[col], runs[(scn, c)][0].data[col])
                   for c in ints[1:] for col in ("ccr1", "ccr2", "ccr3", "f_hat_hz", "vg_hat_v")) if ints else None
        if len(ints) > 1:
            doc.p(f"{scn}: {', '.join(ints)} give identical compare values and estimates: "
                  f"{'yes' if same else 'NO'}.")
        shown = {c: runs[(scn, c)][0] for c in ("float", "sil") if (scn, c) in runs}
        path = out / "fig" / f"{scn}.png"
        _plot_compare(shown, f"{scn}: float64 reference vs generated C (SIL)", path,
                      {"float": "float", "sil": "SIL"})
        doc.img(path, f"{scn}: dq currents with references, phi, frequency and amplitude estimates")

    # 7. adaptive vs conventional
    doc.h(2, SECTIONS[6])
    cmp_runs = {"adaptive": runs.get(("paper_vg_step", "float"), (None,))[0]}
    rows = []
    for sc in (1.0, 0.55):
        c = with_overrides(cfg, pll={"kind": "conventional_atan", **scaled_gains(cfg, sc)})
        say(f"report: paper_vg_step conventional x{sc:g}")
        res, m = _run(c, "paper_vg_step", "float", out / "runs" / f"paper_vg_step_conventional_x{sc:g}")
        cmp_runs[f"conventional x{sc:g}"] = res
        rows.append([f"conventional ATAN x{sc:g}", _ms(m["events"][0]["phase_settle_s"]),
                     _ms(m["events"][1]["phase_settle_s"]), f"{m['final']['phi_err_deg']:.3f}",
                     f"{m['trip_t_s']:g} s ({', '.join(m['faults'])})" if m["tripped"] else "no"])
    if ("paper_vg_step", "float") in runs:
        m = runs[("paper_vg_step", "float")][1]
        rows.insert(0, ["adaptive ATAN", _ms(m["events"][0]["phase_settle_s"]), _ms(m["events"][1]["phase_settle_s"]),
                        f"{m['final']['phi_err_deg']:.3f}", "yes" if m["tripped"] else "no"])
    doc.table(["PLL (float)", "start: phase settle", "after the -20 % step", "final phi err [deg]", "trip"], rows)
    cmp_runs = {k: v for k, v in cmp_runs.items() if v is not None}
    path = out / "fig" / "comparison.png"
    _plot_compare(cmp_runs, "paper_vg_step: adaptive vs conventional ATAN-PLL", path, {k: k for k in cmp_runs},
                  by_run=True)
    doc.img(path, "Amplitude step at 1.5 s: the adaptive PLL against the conventional one on the PCC voltage")

    # 8. battery
    doc.h(2, SECTIONS[7])
    bat = None
    if battery:
        say("report: robustness battery")
        from .battery import CASES
        bat = run_battery(cfg, "sil", cases=CASES if battery_cases is None else
                          tuple(c for c in CASES if c.name in battery_cases))
        (out / "runs").mkdir(parents=True, exist_ok=True)
        (out / "runs" / "battery.json").write_text(json.dumps(bat, indent=2) + "\n")
        from .battery import battery_summary_markdown
        for text in (battery_summary_markdown(bat), battery_markdown(bat)):
            lines = text.splitlines()
            doc.p(lines[0])
            head = [c.strip() for c in lines[2].strip("|").split("|")]
            doc.table(head, [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[4:] if ln.startswith("|")])
    else:
        doc.p("Not run (--no-battery).")

    # 9. the operating envelope
    doc.h(2, SECTIONS[8])
    env = None
    if envelope:
        import time
        from .envelope import CRITERIA, run_envelope, write_envelope
        say(f"report: operating envelope ({envelope_points} values per axis, sil)")
        t0 = time.perf_counter()
        env = run_envelope(cfg, "sil", envelope_points)
        paths = write_envelope(env, out / "runs" / "envelope", cfg, "sil", time.perf_counter() - t0)
        failed = [r for r in env if not r["passed"]]
        locks = [r["lock_s"] for r in env if r["lock_s"] is not None]
        e = cfg.envelope
        doc.p(f"Cold starts of the generated C (SIL) over frequency {e.f_min_pu * cfg.grid.f_hz:g}-"
              f"{e.f_max_pu * cfg.grid.f_hz:g} Hz x amplitude {e.vg_min_pu:g}-{e.vg_max_pu:g} pu x grid strength "
              f"{e.strength_min:g}-{e.strength_max:g} x power {e.p_min_w:g}-{cfg.reference.p_ref_w:g} W "
              f"({envelope_points} values per axis), starts during a +-{e.rocof_hz_s:g} Hz/s ramp and a trip and "
              f"reset off nominal: {len(env)} points, {len(failed)} failed, worst lock "
              f"{_ms(max(locks) if locks else None)}. Criteria: in RUN within {CRITERIA['lock_s'] * 1e3:g} ms, "
              f"final |f error| <= {CRITERIA['f_err_hz']} Hz, |Vg error| <= {CRITERIA['vg_err_pct']} %, current "
              f"error <= {CRITERIA['i_err_pct']} %. `pll-codegen envelope` runs the full grid.")
        fig = out / "fig" / "envelope.png"
        fig.parent.mkdir(parents=True, exist_ok=True)
        fig.write_bytes(paths[3].read_bytes())
        doc.img(fig, "Time to RUN over the envelope, one panel per grid strength (x: a failed point)")
        if failed:
            doc.table(["point", "why"], [[r["name"], r["why"]] for r in failed])
    else:
        doc.p("Not run (--no-envelope).")

    md = out / "report.md"
    md.write_text(doc.markdown(out), encoding="utf-8")
    ht = out / "report.html"
    ht.write_text(doc.html(), encoding="utf-8")
    return {"markdown": md, "html": ht, "runs": runs, "bench": bench, "battery": bat, "envelope": env}
