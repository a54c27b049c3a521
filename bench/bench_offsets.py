"""Sensor offsets anywhere in the operating envelope: phase ripple and frequency error.

For each controller (float, the generated C in SIL), each grid frequency at the edges of the
envelope and nominal, and each offset (2 V on each voltage channel, 50 mA on each current
channel, present from the start), runs 1.2 s from a cold start at rated power and prints the
phase-error ripple peak to peak [deg] and the mean frequency error [mHz] over the last 0.3 s,
and the worst of each. Targets: 0.1 deg, 1 mHz.

Run: ``.venv/bin/python bench/bench_offsets.py [--controllers float,sil] [--dc-block EPS]``
"""
from __future__ import annotations

import argparse

import numpy as np

from host_sim.runner import run_scenario
from pll_codegen.config import load_config, with_overrides
from pll_codegen.range_file import analyse_when_missing
from pll_codegen.scenario import parse_scenario

# --dc-block makes a configuration no range file holds: analyse it (cached) rather than refuse
analyse_when_missing(True)

OFFSETS = [("va", 2.0), ("vb", -2.0), ("vc", 2.0), ("ia", 0.05), ("ib", -0.05), ("iga", 0.05), ("igc", -0.05)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", default="float,sil")
    ap.add_argument("--dc-block", type=float, default=None, help="ls.dc_block_rad_s (default: the config's)")
    args = ap.parse_args()
    cfg = load_config()
    if args.dc_block is not None:
        cfg = with_overrides(cfg, ls={"dc_block_rad_s": args.dc_block})
    env, f0 = cfg.envelope, cfg.grid.f_hz
    freqs = (env.f_min_pu * f0, f0, env.f_max_pu * f0)
    tail = int(round(0.3 / cfg.ts_s))
    print(f"dc_block_rad_s = {cfg.ls.dc_block_rad_s}")
    print(f"{'controller':10s} {'f [Hz]':>7s} {'channel':>7s} {'offset':>7s} {'ripple p-p [deg]':>17s} "
          f"{'f err [mHz]':>12s}")
    for ctl in args.controllers.split(","):
        worst_r = worst_f = 0.0
        for f in freqs:
            for ch, val in OFFSETS:
                d = {"name": "offset", "duration": 1.2, "p_ref": cfg.reference.p_ref_w,
                     "grid": {"frequency": f, "amplitude": cfg.grid.vg_v},
                     "event": [{"t": 1e-4, "sensor_offset": {"channel": ch, "value": val}}]}
                r = run_scenario(cfg, parse_scenario(d), ctl).data
                rip = float(np.ptp(r["phi_err_deg"][-tail:]))
                fe = float(np.mean(r["f_hat_hz"][-tail:] - r["f_true_hz"][-tail:])) * 1e3
                worst_r, worst_f = max(worst_r, rip), max(worst_f, abs(fe))
                print(f"{ctl:10s} {f:7.2f} {ch:>7s} {val:7g} {rip:17.4f} {fe:12.4f}")
        print(f"{ctl}: worst ripple {worst_r:.4f} deg p-p, worst frequency error {worst_f:.4f} mHz")


if __name__ == "__main__":
    main()
