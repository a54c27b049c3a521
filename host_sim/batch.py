"""The batched SIL: K closed-loop runs of one configuration in lockstep (the sweeps' unit of work).

The plant (:class:`host_sim.plant.Plant`'s model: the LC filter and Thevenin grid with
the averaged converter, integrated exactly per period, and the DC link) is vectorised
over K instances in numpy, each with its own parameters (the scenario's L, C, Lg, rg and
DC-source scales), sensor errors, enable time and events; the generated C steps the K
controllers in one call (``ctrl_step_batch``, host only, which calls the very
``ctrl_step`` of a single run). The loop follows :func:`host_sim.closed_loop.run_closed_loop`
step for step: the boot step with the enable released before t = 0, one period of
delay from the compare values to the pole voltages, the converter current taken to
zero (its energy to the DC link) while the outputs are off.

What a batch takes: scenarios whose events are among :data:`BATCH_EVENTS` and that have
no noise, stuck or saturated sensors, distortion or short (their static sensor gain and
offset errors are taken). An instance whose converter current comes near the hardware
trip (half of ``protection.i_hw_trip_a``, where the single run integrates the period in
sub-steps to find the instant of the trip) is flagged and must be run singly
(:func:`run_batch` does so); so is a scenario the batch does not take.

The numpy plant sums its matrix products in another order than the single run's, so
the two agree to rounding, not bit for bit; the controller's arithmetic is the same
ctrl_step. ``tests/test_batch.py`` compares both: the C batch bit for bit with K single
steps, the batched runs' metrics with the single runs'.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy.linalg import expm

from pll_codegen import abi
from pll_codegen.config import Config
from pll_codegen.scenario import CHANNELS, Scenario

from .closed_loop import RunResult

__all__ = ["BATCH_EVENTS", "batchable", "BatchSil", "run_batch", "RECORD_BYTES", "MEMORY_BYTES"]

#: what the batch records per instance and period for the metrics [bytes], and the most a
#: batch may hold (longer scenarios run in smaller batches)
RECORD_BYTES = 45
MEMORY_BYTES = 1_000_000_000

#: the event kinds a batch takes
BATCH_EVENTS = frozenset({"p_ref", "grid_frequency", "grid_amplitude", "grid_phase_jump", "vdc_v", "enable",
                          "disable"})
_F_ENABLE, _F_BREAK = abi.FLAG_BITS["ENABLE"], abi.FLAG_BITS["BREAK"]
_RUN, _FAULT = abi.STATE_CODES["RUN"], abi.STATE_CODES["FAULT"]
_SQ3_2 = 0.5 * math.sqrt(3.0)
_BAM = 2.0 * math.pi / 2.0 ** 32
_TEL = {name: idx for idx, name, _ in abi.TELEMETRY}


def batchable(scn: Scenario) -> str | None:
    """None when a batch takes ``scn``; else why not."""
    for ev in scn.events:
        if ev.kind not in BATCH_EVENTS:
            return f"event kind {ev.kind} (a batch takes {', '.join(sorted(BATCH_EVENTS))})"
    return None


class BatchSil:
    """The generated C for ``cfg`` with its batch entry point, and the loop of
    :meth:`run` over a list of scenarios."""

    def __init__(self, cfg: Config, design=None):
        from pll_codegen.design import design_for

        from .adapters import SensorFrontEnd
        from .sil import build_controller
        self.cfg = cfg
        self.design = design_for(cfg) if design is None else design
        self.params = self.design.params
        self.facts = self.design.facts
        self.ffi, self.lib = build_controller(cfg)
        self.front = SensorFrontEnd(cfg, self.facts)

    def _phi(self, pl: dict, j: int, w: float, enabled: bool) -> np.ndarray:
        key = (j, w, enabled)
        m = self._cache.get(key)
        if m is None:
            lh, r, c, lg, rg = pl["l"][j], pl["r"], pl["c"][j], pl["lg"][j], pl["rg"][j]
            a = np.zeros((10, 10))
            for k in range(2):
                i, v, ig = k, 2 + k, 4 + k
                if enabled:
                    a[i, i] = -r / lh
                    a[i, v] = -1.0 / lh
                    a[i, 8 + k] = 1.0 / lh
                    a[v, i] = 1.0 / c
                a[v, ig] = -1.0 / c
                a[ig, ig] = -rg / lg
                a[ig, v] = 1.0 / lg
                a[ig, 6 + k] = -1.0 / lg
            a[6, 7] = -w
            a[7, 6] = w
            m = expm(a * self.cfg.ts_s)
            self._cache[key] = m
        return m

    def run(self, scenarios: list[Scenario]) -> tuple[list[RunResult], np.ndarray]:
        """Run the scenarios in lockstep: (one :class:`RunResult` each, with the columns
        the metrics read; the flags of the instances that must be run singly)."""
        for s in scenarios:
            why = batchable(s)
            if why:
                raise ValueError(f"scenario {s.name}: not for a batch: {why}")
        cfg, ffi, lib, facts = self.cfg, self.ffi, self.lib, self.facts
        K = len(scenarios)
        ts = cfg.ts_s
        n = int(round(max(s.duration for s in scenarios) / ts))
        ns = np.array([int(round(s.duration / ts)) for s in scenarios])
        t0 = time.perf_counter()
        self._cache: dict = {}
        p = cfg.plant
        pl = {"l": np.array([p.l_h * s.l_scale for s in scenarios]), "r": p.r_ohm,
              "c": np.array([p.c_f * s.c_scale for s in scenarios]),
              "lg": np.array([p.lg_h * s.lg_scale for s in scenarios]),
              "rg": np.array([p.rg_ohm * s.rg_scale for s in scenarios])}
        w = np.array([2.0 * math.pi * s.grid_frequency for s in scenarios])
        f_hz = np.array([s.grid_frequency for s in scenarios])
        amp = np.array([s.grid_amplitude for s in scenarios])
        # the grid connected long before: the open-circuit steady state (Plant.settle_open)
        # the state as rows over the instances (structure of arrays: every operation below runs
        # on contiguous rows): X[:, j] is instance j's [i_a, i_b, v_a, v_b, ig_a, ig_b, vg_a, vg_b, u_a, u_b]
        X = np.zeros((10, K))
        X[7] = -amp                                         # grid angle 0: Vg [sin 0, -cos 0]
        vg = X[6] + 1j * X[7]
        v = vg / (1.0 - w * w * pl["lg"] * pl["c"] + 1j * w * pl["c"] * pl["rg"])
        ig = -1j * w * pl["c"] * v
        X[2], X[3], X[4], X[5] = v.real, v.imag, ig.real, ig.imag
        phi_on = np.stack([self._phi(pl, j, w[j], True) for j in range(K)], axis=2)     # (10, 10, K)
        phi_off = np.stack([self._phi(pl, j, w[j], False) for j in range(K)], axis=2)
        # DC link
        rs, cdc = p.dc_source_ohm, p.dc_link_f
        e_dc = np.array([cfg.converter.vdc_v * s.vdc_scale for s in scenarios])
        vdc = e_dc.copy()
        decay = math.exp(-ts / (rs * cdc)) if rs * cdc > 0 else 0.0
        # sensors: static gain and offset errors
        gain = np.ones((10, K))
        off = np.zeros((10, K))
        ic, vc, dc = facts.current_chain, facts.voltage_chain, facts.vdc_chain
        lsb = np.array([ic.phys_per_lsb] * 6 + [vc.phys_per_lsb] * 3 + [dc.phys_per_lsb])
        for j, s in enumerate(scenarios):
            for ch, pct in s.sensor_gain_pct:
                gain[CHANNELS.index(ch), j] = 1.0 + pct / 100.0
            for ch, o in s.sensor_offset_lsb:
                off[CHANNELS.index(ch), j] = o * lsb[CHANNELS.index(ch)]
        faults_on = bool(np.any(gain != 1.0) or np.any(off != 0.0))
        # the controllers
        st = ffi.new("ctrl_state_t[]", K)
        inp = ffi.new("ctrl_input_t[]", K)
        out = ffi.new("ctrl_output_t[]", K)
        isz, osz = ffi.sizeof("ctrl_input_t"), ffi.sizeof("ctrl_output_t")
        ib = np.frombuffer(ffi.buffer(inp), dtype=np.uint8).reshape(K, isz)
        ob = np.frombuffer(ffi.buffer(out), dtype=np.uint8).reshape(K, osz)
        o_in = {f: ffi.offsetof("ctrl_input_t", f) for f in ("i_abc", "ig_abc", "v_abc", "vdc", "flags")}
        o_out = {f: ffi.offsetof("ctrl_output_t", f) for f in ("ccr", "enable", "state", "fault", "telemetry")}
        codes = ib[:, o_in["i_abc"]:o_in["vdc"] + 2].view(np.uint16)          # 10 codes, contiguous
        flags_v = ib[:, o_in["flags"]:o_in["flags"] + 4].view(np.uint32)[:, 0]
        ccr_v = ob[:, o_out["ccr"]:o_out["ccr"] + 6].view(np.uint16)
        en_v = ob[:, o_out["enable"]]
        state_v = ob[:, o_out["state"]]
        fault_v = ob[:, o_out["fault"]:o_out["fault"] + 4].view(np.uint32)[:, 0]
        nt = len(abi.TELEMETRY)
        tel_v = ob[:, o_out["telemetry"]:o_out["telemetry"] + 4 * nt].view(np.int32)
        assert o_in["vdc"] - o_in["i_abc"] == 18 and codes.shape == (K, 10)
        phi_ref = np.zeros(K)
        target = np.zeros((K, 2))

        def set_power(j: int, p_w: float) -> None:
            op = facts.operating_point(p_w)
            phi_ref[j], target[j] = op.phi_ref_rad, op.i_ref
            lib.ctrl_set_reference(st + j, *self.params.targets(op))

        for j, s in enumerate(scenarios):
            lib.ctrl_init(st + j)
            set_power(j, s.p_ref)
        # events by sample
        at: dict[int, list] = {}
        ev_samples = []
        for j, s in enumerate(scenarios):
            ev_samples.append([int(round(ev.t / ts)) for ev in s.events])
            for ev in s.events:
                at.setdefault(int(round(ev.t / ts)), []).append((j, ev))
        k_enable = np.array([int(round(s.enable_t / ts)) for s in scenarios])
        enabled = k_enable <= 0
        hw_limit = cfg.protection.i_hw_trip_a
        near_trip = np.zeros(K, dtype=bool)
        arr = self.params.arr
        # recorded (what the metrics read)
        rec = {name: np.zeros((n, K), dtype=dt) for name, dt in (
            ("phi_err_deg", np.float32), ("i_err", np.float32), ("state", np.uint8), ("fault", np.uint32),
            ("f_true_hz", np.float64), ("vg_true_v", np.float64))}
        tel_cols = [_TEL[c] for c in ("f_hat", "vg_hat", "saturated", "sync_tries", "zg_state", "rg_hat", "lg_hat")]
        tel_rec = np.zeros((len(tel_cols), n, K), dtype=np.int32)
        i_peak = np.zeros(K)
        i_rated = facts.i_rated_a
        q16 = 1.0 / 65536.0

        # the ten chains' constants as rows (SensorFrontEnd's arithmetic, vectorised)
        chains = [ic] * 6 + [vc] * 3 + [dc]
        col = lambda a: np.array([getattr(ch, a) for ch in chains])[:, None]  # noqa: E731
        c_lo, c_hi, c_off, c_g = col("clip_lo"), col("clip_hi"), col("offset_v"), col("gain_v_per_unit")
        c_lsb, c_top = col("lsb_v"), col("code_max")
        vals = np.zeros((10, K))
        xb = np.zeros((10, K))
        code_t = np.zeros((10, K), dtype=np.uint16)
        pairs = ((0, 0, 1), (3, 4, 5), (6, 2, 3))       # (first channel, alpha state, beta state)

        # inv_clarke of (i, ig, v) as one product: the states 0..5 to the nine phase values
        T = np.zeros((9, 6))
        for c0, sa, sb in pairs:
            T[c0, sa], T[c0 + 1, sa], T[c0 + 2, sa] = 1.0, -0.5, -0.5
            T[c0 + 1, sb], T[c0 + 2, sb] = _SQ3_2, -_SQ3_2

        def measure(raw: bool = False):
            np.matmul(T, X[:6], out=vals[:9])
            vals[9] = vdc
            if faults_on and not raw:
                np.multiply(vals, gain, out=xb)
                np.add(xb, off, out=xb)
            else:
                np.copyto(xb, vals)
            np.maximum(xb, c_lo, out=xb)                    # the chain's clip (np.clip is slower)
            np.minimum(xb, c_hi, out=xb)
            # SensorFrontEnd's arithmetic, in place: floor((off + g x) / lsb + 0.5), the rails
            np.multiply(xb, c_g, out=xb)
            np.add(xb, c_off, out=xb)
            np.divide(xb, c_lsb, out=xb)
            np.add(xb, 0.5, out=xb)
            np.floor(xb, out=xb)
            np.maximum(xb, 0.0, out=xb)                     # the ADC's rails
            np.minimum(xb, c_top, out=xb)
            np.copyto(code_t, xb, casting="unsafe")
            codes[:] = code_t.T

        measure(raw=True)                                   # the single run's boot step reads the plant as it is
        flags_v[:] = 0
        lib.ctrl_step_batch(st, inp, out, K)                 # the boot step, enable released
        pending = None                                      # pole voltages (alpha, beta) per instance
        U = np.array([[2.0, 0.0], [-1.0, math.sqrt(3.0)], [-1.0, -math.sqrt(3.0)]]) / (3.0 * arr)
        pend_on = np.zeros(K, dtype=bool)
        for k in range(n):
            enabled |= k_enable == k                        # before the events, as the single run
            if k in at:
                for j, ev in at[k]:
                    if ev.kind == "p_ref":
                        set_power(j, ev.value)
                    elif ev.kind == "grid_frequency":
                        f_hz[j] = ev.value
                        w[j] = 2.0 * math.pi * ev.value
                        phi_on[:, :, j] = self._phi(pl, j, w[j], True)
                        phi_off[:, :, j] = self._phi(pl, j, w[j], False)
                    elif ev.kind in ("grid_amplitude", "grid_phase_jump"):
                        th = math.atan2(X[6, j], -X[7, j])
                        if ev.kind == "grid_amplitude":
                            amp[j] = ev.value
                        else:
                            th += math.radians(ev.value)
                        X[6, j], X[7, j] = amp[j] * math.sin(th), -amp[j] * math.cos(th)
                    elif ev.kind == "vdc_v":
                        e_dc[j] = ev.value
                    elif ev.kind == "enable":
                        enabled[j] = True
                    elif ev.kind == "disable":
                        enabled[j] = False
            measure()
            flags_v[:] = np.where(enabled, _F_ENABLE, 0)
            lib.ctrl_step_batch(st, inp, out, K)
            # the record: the true angle and current in the controller's frame
            th = (tel_v[:, _TEL["theta"]].astype(np.int64) & 0xFFFFFFFF) * _BAM
            s_, c_ = np.sin(th), np.cos(th)
            vgd = s_ * X[6] - c_ * X[7]
            vgq = -c_ * X[6] - s_ * X[7]
            err = (np.arctan2(vgq, vgd) - phi_ref + np.pi) % (2 * np.pi) - np.pi
            ed = target[:, 0] - (s_ * X[0] - c_ * X[1])
            eq = target[:, 1] - (-c_ * X[0] - s_ * X[1])
            rec["phi_err_deg"][k] = np.degrees(err)
            rec["i_err"][k] = np.sqrt(ed * ed + eq * eq) / i_rated
            rec["state"][k] = state_v
            rec["fault"][k] = fault_v
            for c_, col_ in enumerate(tel_cols):
                tel_rec[c_, k] = tel_v[:, col_]
            rec["f_true_hz"][k] = f_hz
            rec["vg_true_v"][k] = amp
            np.maximum(i_peak, np.abs(vals[:3]).max(axis=0), out=i_peak)   # the phase currents as measured
            # the plant over the period, with the pole voltages the previous step asked for
            on = pend_on
            # near the hardware trip the single run integrates in sub-steps: flag it
            i2 = X[0] * X[0] + X[1] * X[1]
            near_trip |= on & (i2 > (0.5 * hw_limit) ** 2)
            off_now = ~on & (i2 != 0.0)
            if off_now.any():                                 # the current taken to zero, its energy back
                wl = 0.75 * pl["l"] * i2
                vdc = np.where(off_now, np.sqrt(vdc * vdc + 2.0 * wl / cdc), vdc)
                X[0, off_now] = 0.0
                X[1, off_now] = 0.0
            all_on = on.all()
            if pending is not None and all_on:
                X[8], X[9] = pending[0], pending[1]
            elif pending is not None:
                X[8] = np.where(on, pending[0], 0.0)
                X[9] = np.where(on, pending[1], 0.0)
            else:
                X[8] = X[9] = 0.0
            i0a, i0b = X[0].copy(), X[1].copy()
            if all_on:
                M = phi_on
            elif not on.any():
                M = phi_off
            else:
                M = np.where(on[None, None, :], phi_on, phi_off)
            X = np.einsum("ijk,jk->ik", M, X)
            v_ = vdc
            live = v_ > 1.0                               # a collapsed link delivers nothing
            if all_on and live.all():
                i_dc = 0.75 * (X[8] * (i0a + X[0]) + X[9] * (i0b + X[1])) / v_
            else:
                i_dc = np.where(on & live, 0.75 * (X[8] * (i0a + X[0]) + X[9] * (i0b + X[1]))
                                / np.where(live, v_, 1.0), 0.0)
            if rs == 0.0:
                vdc = e_dc.copy()
            else:
                veq = e_dc - rs * i_dc
                vdc = veq + (v_ - veq) * decay
            # the pole voltages over the next period, from the DC link at its start
            pend_on = (en_v != 0)
            # (alpha, beta) of the pole voltages vdc (ccr / arr - 1/2): the common mode drops out
            uab = (ccr_v @ U) * vdc[:, None]
            pending = (uab[:, 0].copy(), uab[:, 1].copy())
        wall = time.perf_counter() - t0
        results = []
        for j, s in enumerate(scenarios):
            m = ns[j]
            d = {name: a[:m, j].astype(float) for name, a in rec.items()}
            d["f_hat_hz"] = tel_rec[0, :m, j] * q16
            d["vg_hat_v"] = tel_rec[1, :m, j] * q16
            d["saturated"] = tel_rec[2, :m, j].astype(float)
            d["sync_tries"] = tel_rec[3, :m, j].astype(float)
            d["zg_state"] = tel_rec[4, :m, j].astype(float)
            d["rg_hat_ohm"] = tel_rec[5, :m, j] * q16
            d["lg_hat_h"] = tel_rec[6, :m, j] / 2.0 ** 24
            d["t_s"] = np.arange(m) * ts
            # compute_metrics reads the current error as |target - i| / i_rated: give it so
            d["id_target_a"] = d.pop("i_err") * i_rated
            d["iq_target_a"] = np.zeros(m)
            d["id_a"] = np.zeros(m)
            d["iq_a"] = np.zeros(m)
            results.append(RunResult(cfg=cfg, scenario=s, controller="sil-batch", pll=cfg.pll.kind, data=d,
                                     event_samples=ev_samples[j], i_rated_a=i_rated, wall_s=wall / K,
                                     tripped=bool(np.any(d["fault"] != 0)), i_peak_a=float(i_peak[j])))
        return results, near_trip


def run_batch(cfg: Config, scenarios: list[Scenario], design=None, batch: BatchSil | None = None) -> list[RunResult]:
    """The scenarios' runs: in one batch where it takes them, singly (the SIL of
    :func:`host_sim.runner.run_scenario`) where not, or where an instance came near the
    hardware trip."""
    from .runner import run_scenario
    idx = [j for j, s in enumerate(scenarios) if batchable(s) is None]
    out: list = [None] * len(scenarios)
    if idx:
        b = batch or BatchSil(cfg, design)
        # the record holds RECORD_BYTES per instance and period: batches within MEMORY_BYTES
        n = max(int(round(scenarios[j].duration / cfg.ts_s)) for j in idx)
        k_mem = max(1, MEMORY_BYTES // (RECORD_BYTES * n))
        for p in range(0, len(idx), k_mem):
            part = idx[p:p + k_mem]
            res, near = b.run([scenarios[j] for j in part])
            for r, j, nt in zip(res, part, near):
                out[j] = None if nt else r
    for j, s in enumerate(scenarios):
        if out[j] is None:
            out[j] = run_scenario(cfg, s, "sil", design=design)
    return out
