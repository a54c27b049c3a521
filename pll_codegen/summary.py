"""``out/summary.md``: the demo's table of figures."""
from __future__ import annotations

from pathlib import Path

from .config import Config, with_overrides
from .emit import comment_safe_name
from .provenance import config_digest
from .powerflow import operating_point
from .stability import conventional_pll_radius, current_loop_radius, pll_loop_radius

__all__ = ["DEMO_RUNS", "write_summary"]

#: the runs of ``make demo``: the paper's three scenarios with the adaptive PLL,
#: and the amplitude step with the conventional PLL at the paper's gains and at
#: 0.55 x (stable at nominal in this weak grid, see the stability section)
DEMO_RUNS = [
    {"scenario": "paper_p_step", "kind": "adaptive_atan", "gain_scale": 1.0, "controller": "float",
     "dir": "paper_p_step_adaptive"},
    {"scenario": "paper_f_step", "kind": "adaptive_atan", "gain_scale": 1.0, "controller": "float",
     "dir": "paper_f_step_adaptive"},
    {"scenario": "paper_vg_step", "kind": "adaptive_atan", "gain_scale": 1.0, "controller": "float",
     "dir": "paper_vg_step_adaptive"},
    {"scenario": "paper_vg_step", "kind": "conventional_atan", "gain_scale": 1.0, "controller": "float",
     "dir": "paper_vg_step_conventional"},
    {"scenario": "paper_vg_step", "kind": "conventional_atan", "gain_scale": 0.55, "controller": "float",
     "dir": "paper_vg_step_conventional_x0.55"},
    # the generated C, compiled for the host, in the same closed loop
    {"scenario": "paper_p_step", "kind": "adaptive_atan", "gain_scale": 1.0, "controller": "sil",
     "dir": "paper_p_step_adaptive_sil"},
    {"scenario": "paper_f_step", "kind": "adaptive_atan", "gain_scale": 1.0, "controller": "sil",
     "dir": "paper_f_step_adaptive_sil"},
    {"scenario": "paper_vg_step", "kind": "adaptive_atan", "gain_scale": 1.0, "controller": "sil",
     "dir": "paper_vg_step_adaptive_sil"},
]


def _f(x, nd=4, unit=""):
    return "never" if x is None else f"{x:.{nd}g}{unit}"


def write_summary(cfg: Config, results: list[tuple[dict, dict]], out: Path, firmware=None) -> Path:
    """Write ``out/summary.md`` from the demo's (run, metrics) pairs and the firmware build."""
    op = operating_point(cfg, cfg.reference.p_ref_w)
    lines = ["# pll-codegen demo: the paper's scenarios in closed loop", "",
             f"Configuration: `{comment_safe_name(cfg.source)}` (sha256 of the effective configuration: "
             f"`{config_digest(cfg)}`, as in the generated sources' banners). "
             f"Controllers at {cfg.converter.f_pwm_hz:g} Hz with one period "
             "of delay: `float` (float64 reference), `sil` (the generated fixed-point C compiled for the host, "
             "fed with 12-bit ADC codes); exact plant between samples.", "",
             f"Operating point at {cfg.reference.p_ref_w:g} W: phi_ref = {op.phi_ref_deg:.2f} deg, "
             f"i* = [{op.i_ref[0]:.3f}, {op.i_ref[1]:.3f}] A, grid current [{op.ig_ref[0]:.3f}, "
             f"{op.ig_ref[1]:.3f}] A.", "",
             "Settle times: from the event until |phi - phi_ref| < 1 deg (phase) or the converter current "
             "is within 5 % of the rated reference magnitude (current), for the rest of the interval. "
             "Final values: means over the last 50 ms.", "",
             "| run | controller | PLL gains | events: phase / current settle [s] | final phi err [deg] "
             "| f_hat - f [Hz] | Vg_hat err [%] | current err [%] | tripped | real-time factor |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for run, m in results:
        evs = "; ".join(f"{e['kind']}@{e['t_s']:g}: {_f(e['phase_settle_s'])} / {_f(e['current_settle_s'])}"
                        for e in m["events"])
        f = m["final"]
        trip = f"yes, {m['trip_t_s']:g} s ({', '.join(m['faults'])})" if m["tripped"] else "no"
        lines.append(f"| [{run['dir']}]({run['dir']}/waveforms.png) | {run['controller']} "
                     f"| {run['kind']} x{run['gain_scale']:g} | {evs} "
                     f"| {f['phi_err_deg']:.4f} | {f['f_err_hz']:.4g} | {f['vg_err_pct']:.4g} "
                     f"| {f['i_err_pct']:.3g} | {trip} | {m['real_time_factor']:g} |")
    lines += ["", "## Discrete stability (spectral radius of the sampled loops, < 1 is stable)", ""]
    lines.append(f"- current loop, Kp = {cfg.current.kp_v_per_a:g} V/A, Ki = {cfg.current.ki_v_per_as:g} V/(A s): "
                 f"{current_loop_radius(cfg, cfg.current.kp_v_per_a, cfg.current.ki_v_per_as):.5f}; "
                 f"the paper's Kp = 1250, Ki = 50000: {current_loop_radius(cfg, 1250.0, 50000.0):.3f}")
    lines.append(f"- PLL loop with an exact detector, Kp = {cfg.pll_gains[0]:.4g}, Ki = {cfg.pll_gains[1]:.4g}: "
                 f"{pll_loop_radius(cfg):.6f}")
    conv = with_overrides(cfg, pll={"kind": "conventional_atan"})
    for scale in (1.0, 0.55):
        lines.append(f"- conventional ATAN-PLL on the PCC voltage, gains x{scale:g}: "
                     f"{conventional_pll_radius(conv, scale):.6f} at nominal, "
                     f"{conventional_pll_radius(conv, scale, 0.8):.6f} after the -20 % amplitude step")
    lines.append("")
    lines += ["## Firmware", ""]
    if firmware is None:
        lines.append("Not built: arm-none-eabi-gcc is missing (see the README).")
    else:
        rel = lambda p: Path(p).relative_to(Path(out)) if Path(p).is_relative_to(Path(out)) else p
        size = [ln for ln in firmware.log.splitlines() if "firmware.elf" in ln and ln.strip()[:1].isdigit()]
        lines.append(f"Generated sources in `{rel(firmware.generated)}/`, image `{rel(firmware.elf)}` "
                     f"(also `.bin`, `.hex`, `.map`).")
        if size:
            t, d, b = (int(x) for x in size[-1].split()[:3])
            lines.append(f"Size: text {t} B, data {d} B, bss {b} B (flash {t + d} of 1048576 B, "
                         f"RAM {d + b} of 131072 B + CCM).")
    lines.append("")
    path = Path(out) / "summary.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
