"""A synthetic test bench for the protection: the controller fed with ADC codes of a
grid we set directly (a balanced sinusoid of any amplitude and frequency at the PCC, a
frequency ramp, the DC link, the currents), not through the plant.

The grid-code stages trip on the PCC voltage's amplitude and on the frequency estimate;
in closed loop both depend on the converter's own current, so a threshold cannot be
approached to a volt or a tenth of a hertz there. Here the currents are what the test
says (zero by default: the converter runs its loop, nothing flows), the voltage is
exactly the one asked for, and the controller (the C SIL by default, or any object with
the golden model's ``step(i_codes, ig_codes, v_codes, flags, vdc)``) reaches RUN on it
first. ``pll_codegen.bench``'s protection table and ``tests/test_protection.py`` use it.
"""
from __future__ import annotations

import math

from pll_codegen import abi
from pll_codegen.config import PRESETS, Config, grid_code_values, with_preset
from pll_codegen.facts import facts_for
from pll_codegen.quantise import params_for

from .adapters import SensorFrontEnd

__all__ = ["Bench", "first_fault", "trip_table", "trip_markdown", "STAGES"]

_RUN = abi.STATE_CODES["RUN"]
_ENABLE = abi.FLAG_BITS["ENABLE"]
_TWO_THIRDS_PI = 2.0 * math.pi / 3.0


def first_fault(fault: int) -> list[str]:
    """The names of the bits of a fault word."""
    return [name for bit, name in abi.FAULT_NAMES.items() if fault & bit]


class Bench:
    """The controller ``impl`` for ``cfg`` (default: the C SIL) on a synthetic grid."""

    def __init__(self, cfg: Config, impl=None):
        if impl is None:
            from .sil import CStep
            impl = CStep(cfg)
        self.cfg, self.impl = cfg, impl
        self.facts = facts_for(cfg)
        self.front = SensorFrontEnd(cfg, self.facts)
        self.params = params_for(cfg)
        self.ts = cfg.ts_s
        self.t = 0.0
        self.phase = 0.0
        self.amp = cfg.grid.vg_v          #: PCC voltage amplitude [V]
        self.f = cfg.grid.f_hz            #: grid frequency [Hz]
        self.rocof = 0.0                  #: frequency ramp [Hz/s]
        self.vdc = cfg.converter.vdc_v    #: DC-link voltage [V]
        self.i_abc = (0.0, 0.0, 0.0)      #: converter current [A]
        self.ig_abc = (0.0, 0.0, 0.0)     #: grid current [A]
        self.flags = _ENABLE
        self.out = None

    def _codes(self):
        ph, a = self.phase, self.amp
        v = (a * math.cos(ph), a * math.cos(ph - _TWO_THIRDS_PI), a * math.cos(ph + _TWO_THIRDS_PI))
        ic, gc, vc = self.front.codes(self.i_abc, self.ig_abc, v)
        return ic, gc, vc, self.front.vdc_code(self.vdc)

    def step(self):
        ic, gc, vc, dc = self._codes()
        # the first sample sees the enable released (the controller starts only on an
        # enable it has seen released: a power-up with the switch open)
        flags = self.flags & ~_ENABLE if self.t == 0.0 else self.flags
        self.out = self.impl.step(ic, gc, vc, flags, dc)
        self.f += self.rocof * self.ts
        self.phase = (self.phase + 2.0 * math.pi * self.f * self.ts) % (2.0 * math.pi)
        self.t += self.ts
        return self.out

    def run(self, seconds: float, until=None):
        """Step for ``seconds`` [s], or until ``until(out)`` holds; the time it held at
        (from the start of this call) or None."""
        t0 = self.t
        for _ in range(int(round(seconds / self.ts))):
            out = self.step()
            if until is not None and until(out):
                return self.t - t0
        return None

    def to_run(self, seconds: float = 1.0) -> float:
        """From a cold start to RUN on the nominal grid; the time it took [s]."""
        t = self.run(seconds, lambda o: o.state == _RUN)
        if t is None:
            raise AssertionError(f"no RUN within {seconds} s (state {self.out.state}, fault "
                                 f"{first_fault(self.out.fault)})")
        return t

    def trip_time(self, seconds: float):
        """Run until a fault: (time [s] or None, the fault names)."""
        t = self.run(seconds, lambda o: o.fault != 0)
        return t, first_fault(self.out.fault)


#: the grid-code stages, in the order of the table
STAGES = ("ov1", "ov2", "uv1", "uv2", "of1", "of2", "uf1", "uf2")
_FAULT_OF = {"ov": "grid_overvoltage", "uv": "grid_undervoltage", "of": "overfrequency", "uf": "underfrequency"}


def stage_bench(cfg: Config, stage: str, beyond: bool, impl=None) -> Bench:
    """A bench in RUN with the grid set just beyond (or just inside) ``stage``: the
    voltage 2 % beyond (inside) its threshold, the frequency 0.1 Hz."""
    gc = grid_code_values(cfg)
    b = Bench(cfg, impl)
    b.to_run()
    over = stage[0] == "o"
    if stage[1] == "v":
        b.amp = gc[stage + "_pu"] * cfg.grid.vg_v * (1.02 if beyond == over else 0.98)
    else:
        f = cfg.grid.f_hz + (gc[stage + "_hz"] if over else -gc[stage + "_hz"])
        b.f = f + (0.1 if beyond == over else -0.1)
    return b


def trip_table(cfg: Config, presets=None, max_clear_s: float = 400.0, progress=None) -> list[dict]:
    """The measured trip time of every grid-code stage of each preset (default: the
    configured one and every named preset), the grid set just beyond the threshold, and of
    the ROCOF limit (a ramp at 1.15 times it). Stages that clear slower than
    ``max_clear_s`` are listed without a measurement. Rows: preset, stage, threshold (text),
    clear_s, allowed_s (the clearing time; for ROCOF, plus twice its measuring window),
    trip_s (None: no trip), fault (the names; None: not run), expected."""
    presets = list(presets) if presets else ["custom", *PRESETS]
    rows = []
    for preset in presets:
        c = with_preset(cfg, preset)
        gc = grid_code_values(c)
        for stage in STAGES:
            clear = gc[stage + "_s"]
            if stage[1] == "v":
                thr = f"{'>' if stage[0] == 'o' else '<'} {gc[stage + '_pu']:.3f} pu"
            else:
                sign = 1 if stage[0] == "o" else -1
                thr = f"{'>' if sign > 0 else '<'} {c.grid.f_hz + sign * gc[stage + '_hz']:.3f} Hz"
            row = {"preset": preset, "stage": stage, "threshold": thr, "clear_s": clear, "allowed_s": clear,
                   "trip_s": None, "fault": None}
            if clear <= max_clear_s:
                if progress:
                    progress(f"bench --protection: {preset} {stage} (clears in {clear:g} s)")
                t, names = stage_bench(c, stage, True).trip_time(clear + 0.2)
                row.update(trip_s=t, fault=names, expected=_FAULT_OF[stage[:2]])
            rows.append(row)
        # a ramp at 1.15 times the limit, downward, stopped before a frequency stage that
        # would clear within the run (the ROCOF limit is what is measured)
        window = c.protection.rocof_window_s
        allowed = gc["rocof_s"] + 2 * window        # df/dt is measured over the window
        rate = 1.15 * gc["rocof_hz_s"]
        run = allowed + 0.2
        near = [gc[st + "_hz"] for st in ("uf1", "uf2") if gc[st + "_s"] < run]
        if near:
            run = min(run, 0.9 * min(near) / rate)
        b = Bench(c)
        b.to_run()
        b.rocof = -rate
        t, names = b.trip_time(run)
        rows.append({"preset": preset, "stage": "rocof", "threshold": f"> {gc['rocof_hz_s']:g} Hz/s",
                     "clear_s": gc["rocof_s"], "allowed_s": allowed, "trip_s": t, "fault": names,
                     "expected": "rocof"})
    return rows


def trip_markdown(rows: list[dict]) -> str:
    """The table of :func:`trip_table` as Markdown."""
    out = ["| preset | stage | threshold | clearing time [s] | allowed [s] | measured trip [s] | fault |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["fault"] is None:
            meas, fault = "not run (longer than --protection-max-s)", ""
        else:
            meas = "no trip" if r["trip_s"] is None else f"{r['trip_s']:.4f}"
            fault = ", ".join(r["fault"]) or "-"
            if r["fault"] != [r["expected"]]:
                fault += f" (expected {r['expected']})"
        out.append(f"| {r['preset']} | {r['stage']} | {r['threshold']} | {r['clear_s']:g} | {r['allowed_s']:g} | {meas} | {fault} |")
    return "\n".join(out) + "\n"
