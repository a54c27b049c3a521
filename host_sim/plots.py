"""Plots in the manner of the paper's figures: dq currents with references,
the angle phi in degrees, the frequency and amplitude estimates; then the DC link
with the operator enable."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .runner import RunResult  # noqa: E402

__all__ = ["plot_run"]


def _panel_set(res: RunResult, sl: slice, title: str, path: Path) -> None:
    d = res.data
    t = d["t_s"][sl]
    fig, ax = plt.subplots(5, 1, figsize=(8.0, 11.0), sharex=True)
    ax[0].plot(t, d["id_a"][sl], label="$i_d$", color="C0")
    ax[0].plot(t, d["iq_a"][sl], label="$i_q$", color="C1")
    ax[0].plot(t, d["id_target_a"][sl], "--", label="$i_d^*$", color="C0", alpha=0.7)
    ax[0].plot(t, d["iq_target_a"][sl], "--", label="$i_q^*$", color="C1", alpha=0.7)
    ax[0].set_ylabel("converter current [A]")
    ax[1].plot(t, d["phi_deg"][sl], label=r"$\varphi$ (true)", color="C2")
    ax[1].plot(t, d["phi_ref_deg"][sl], "--", label=r"$\varphi^{ref}$", color="k", alpha=0.7)
    ax[1].set_ylabel(r"$\varphi$ [deg]")
    ax[2].plot(t, d["f_hat_hz"][sl], label=r"$\hat f$", color="C3")
    ax[2].plot(t, d["f_true_hz"][sl], "--", label="$f$ (grid)", color="k", alpha=0.7)
    ax[2].set_ylabel("frequency [Hz]")
    ax[3].plot(t, d["vg_hat_v"][sl], label=r"$\hat V_g$", color="C4")
    ax[3].plot(t, d["vg_true_v"][sl], "--", label="$V_g$ (grid)", color="k", alpha=0.7)
    ax[3].set_ylabel("amplitude [V]")
    ax[4].plot(t, d["vdc_v"][sl], label="$V_{dc}$ (plant)", color="C5")
    ax[4].set_ylabel("DC link [V]")
    en = ax[4].twinx()
    en.step(t, d["enabled"][sl], where="post", color="k", alpha=0.5, label="enable (operator)")
    en.set_ylim(-0.1, 1.1)
    en.set_yticks([0, 1])
    en.legend(loc="lower right", fontsize=8)
    ax[4].set_xlabel("t [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8, ncol=4)
    # keep a diverging run readable: clip the estimate axes to sane spans
    f0 = float(np.median(d["f_true_hz"]))
    ax[2].set_ylim(f0 - 5.0, f0 + 5.0)
    v0 = float(np.max(d["vg_true_v"]))
    ax[3].set_ylim(0.0, 1.6 * v0)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_run(res: RunResult, out_dir: Path) -> list[Path]:
    """Write ``waveforms.png`` (whole run) and ``event_N.png`` (a zoom on each
    event: 50 ms before to 300 ms after). Returns the paths."""
    out_dir = Path(out_dir)
    ts = res.cfg.ts_s
    n = len(res.data["t_s"])
    title = f"{res.scenario.name}: {res.pll}, controller {res.controller}"
    paths = [out_dir / "waveforms.png"]
    _panel_set(res, slice(0, n), title, paths[0])
    for j, k in enumerate(res.event_samples, start=1):
        k0 = max(0, k - int(0.05 / ts))
        k1 = min(n, k + int(0.3 / ts))
        ev = res.scenario.events[j - 1]
        p = out_dir / f"event_{j}.png"
        _panel_set(res, slice(k0, k1), f"{title}\nevent {j}: {ev.kind} = {_value(ev.value)} at {ev.t:g} s", p)
        paths.append(p)
    return paths


def _value(v) -> str:
    """An event's value for a title: a number, true, a channel, or a (channel, value) pair."""
    if v is True:
        return "true"
    if isinstance(v, (int, float)):
        return f"{v:g}"
    return str(v)
