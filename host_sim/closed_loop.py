"""The closed loop: a controller at the control rate against the exact plant.

Timing (docs/design.md, "Sampling and timing"): at ``t_k`` the ADC samples the plant, the step
computes compare values, and they take effect at the next timer update, so
they drive the plant over ``[t_{k+1}, t_{k+2})``: one period of delay. The plant
is integrated exactly between samples with the converter voltage held.
Events happen on the sample grid (``t`` rounded to the nearest period).

:func:`run_closed_loop` takes the controller as an object (anything with ``step``,
``set_power``, ``decode`` and ``arr``): it is the core the range analysis runs the
float model in (:mod:`pll_codegen.ranges`), below the fixed-point design, so it
knows no integer controller; :func:`host_sim.runner.run_scenario` makes a
controller by name (float, fixed, SIL, PIL) and runs it here.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pll_codegen.config import Config
from pll_codegen.facts import Facts, facts_for
from pll_codegen.model import FLAG_BREAK, FLAG_ENABLE, FLAG_RESET, State
from pll_codegen.scenario import CHANNELS, Scenario

from .plant import Plant

__all__ = ["RunResult", "COLUMNS", "MeasurementFaults", "run_closed_loop", "terminal_progress"]

#: recorded signals: name -> unit
COLUMNS = {
    "t_s": "s",
    "phi_err_deg": "deg",      # true grid-voltage angle in the controller frame minus phi_ref
    "phi_deg": "deg",          # true grid-voltage angle in the controller frame
    "phi_ref_deg": "deg",      # its reference
    "id_a": "A", "iq_a": "A",  # converter current in the controller frame (true plant value)
    "id_ref_a": "A", "iq_ref_a": "A",          # reference given to the current PI
    "id_target_a": "A", "iq_target_a": "A",    # steady-state reference (power flow)
    "f_hat_hz": "Hz", "vg_hat_v": "V",
    "f_true_hz": "Hz", "vg_true_v": "V",
    "e_phi_deg": "deg",        # phase-detector output (the controller's own estimate)
    "ccr1": "counts", "ccr2": "counts", "ccr3": "counts",
    "state": "", "enable": "", "fault": "", "saturated": "",
    "i_phase_peak_a": "A",     # largest |converter phase current| at the sample
    "sync_tries": "",          # synchronisation attempts since the cold start or the last reset
    "vdc_v": "V",              # the plant's DC-link voltage at the sample (true value)
    "enabled": "",             # the operator enable level given to the controller (0/1)
    "zg_state": "",            # the grid-impedance identification's outcome (abi.ZG_STATES)
    "rg_hat_ohm": "ohm",       # the grid resistance the observer uses (configured until identified)
    "lg_hat_h": "H",           # the grid inductance the observer uses
}


@dataclass
class RunResult:
    """Everything a closed-loop run recorded, one row per control period."""
    cfg: Config
    scenario: Scenario
    controller: str
    pll: str
    data: dict[str, np.ndarray]
    event_samples: list[int]     #: sample index of each scenario event
    i_rated_a: float             #: magnitude of the current reference at rated power [A]
    wall_s: float
    tripped: bool
    i_peak_a: float = 0.0        #: largest phase current of the converter, sub-steps included [A]


class MeasurementFaults:
    """Sensor faults and ADC noise between the plant and the controller, in
    physical units (the integer controllers' ADC model then quantises them).

    Channels ``ia ib ic iga igb igc va vb vc vdc`` (:data:`CHANNELS`; ``vdc``, index 9,
    through :meth:`apply_vdc`). A fault is an offset [V or A],
    a gain error [%], a stuck reading (held at its value when the fault began)
    or a saturated one (at the chain's upper rail). Noise is Gaussian, given in
    LSB rms of each chain, added before the ADC rounds; its generator is seeded
    from the scenario's name, so a run is reproducible (the DC-link channel draws
    from a generator of its own, so the nine AC channels see the noise they saw
    before it existed).
    """

    VDC = CHANNELS.index("vdc")

    def __init__(self, cfg: Config, seed: int, facts: Facts | None = None):
        facts = facts_for(cfg) if facts is None else facts
        ic, vc, dc = facts.current_chain, facts.voltage_chain, facts.vdc_chain
        self.lsb = [ic.phys_per_lsb] * 6 + [vc.phys_per_lsb] * 3 + [dc.phys_per_lsb]
        self.rail = [ic.rail_hi] * 6 + [vc.rail_hi] * 3 + [dc.rail_hi]
        self.offset = [0.0] * 10
        self.gain = [1.0] * 10
        self.stuck: dict[int, float | None] = {}
        self.saturate: set[int] = set()
        self.noise_lsb = 0.0
        self.rng = np.random.default_rng(seed)
        self.rng_vdc = np.random.default_rng([seed, 1])
        self.last = [0.0] * 10

    @property
    def active(self) -> bool:
        return bool(self.noise_lsb or self.stuck or self.saturate or any(self.offset) or
                    any(g != 1.0 for g in self.gain))

    def apply(self, i_abc, ig_abc, v_abc):
        """The nine AC channels as the controller reads them."""
        vals = [*i_abc, *ig_abc, *v_abc]
        noise = self.rng.normal(0.0, self.noise_lsb, 9) if self.noise_lsb else None
        for j in range(9):
            x = vals[j] * self.gain[j] + self.offset[j]
            if noise is not None:
                x += noise[j] * self.lsb[j]
            if j in self.saturate:
                x = self.rail[j]
            if j in self.stuck:
                if self.stuck[j] is None:
                    self.stuck[j] = self.last[j]
                x = self.stuck[j]
            vals[j] = x
        self.last[0:9] = vals
        return tuple(vals[0:3]), tuple(vals[3:6]), tuple(vals[6:9])

    def apply_vdc(self, vdc: float) -> float:
        """The DC-link voltage as the controller reads it [V]."""
        j = self.VDC
        x = vdc * self.gain[j] + self.offset[j]
        if self.noise_lsb:
            x += self.rng_vdc.normal(0.0, self.noise_lsb) * self.lsb[j]
        if j in self.saturate:
            x = self.rail[j]
        if j in self.stuck:
            if self.stuck[j] is None:
                self.stuck[j] = self.last[j]
            x = self.stuck[j]
        self.last[j] = x
        return x


def _schedule(scn: Scenario, ts: float) -> tuple[dict[int, list], list[int]]:
    """Sample index -> [(action, event)]: starts, and the ends of events with a duration."""
    at: dict[int, list] = {}
    samples = []
    for ev in scn.events:
        k = int(round(ev.t / ts))
        at.setdefault(k, []).append(("start", ev))
        samples.append(k)
        if ev.duration is not None:
            at.setdefault(int(round((ev.t + ev.duration) / ts)), []).append(("end", ev))
    return at, samples


def run_closed_loop(cfg: Config, scn: Scenario, ctrl, controller: str = "float",
                    progress: Callable[[float], None] | None = None,
                    probe: Callable[[object], None] | None = None,
                    on_step: Callable[[int, object], None] | None = None,
                    facts: Facts | None = None) -> RunResult:
    """Run ``scn`` in closed loop with the controller object ``ctrl`` (made for ``cfg``
    at ``scn.p_ref``); ``controller`` names it in the result.

    ``probe(ctrl)``, if given, is called after every step of a float controller
    whose internal signals are then recorded in ``ctrl.sig`` (range analysis).
    The hardware overcurrent trip (TLC372 -> BKIN) is modelled in the plant
    (:meth:`Plant.advance`); once it trips, the outputs stay off and the
    controller's input carries the break flag until a ``reset`` (``ack``) or an
    ``mcu_reset`` event finds the current gone.

    The operator enable (the ENABLE flag, a level) rises at ``scn.enable_t`` and
    follows the ``enable`` and ``disable`` events; the controller starts on an enable
    it has seen released first: the loop steps it once with the enable released before
    t = 0 (the board powered and waiting; not recorded) and releases the enable in the
    period of a ``reset`` event (the old acknowledge-and-restart); an ``ack`` is the acknowledge alone (with the enable held,
    READY until a ``disable`` and an ``enable``), and after an ``mcu_reset`` the enable
    held starts nothing either. The controller is given the
    plant's DC-link voltage (``vdc_v``, through the measurement faults of the
    ``vdc`` channel); the pole voltages it commands are applied with the plant's
    actual DC link. The firmware's backup-domain fault record is modelled: it
    holds the output's fault word whenever that is non-zero (the firmware writes
    it at a trip) and is cleared when the controller leaves FAULT after an
    acknowledge; an ``mcu_reset`` event reboots the controller with it
    (``ctrl.mcu_reset(record)``: READY, or FAULT when a fault was recorded), and
    the outputs are off from the reboot on.

    The controller is called as ``ctrl.step(i_abc, ig_abc, v_abc, flags, vdc_v)``,
    every argument positional (wrappers must take a fifth one).
    ``on_step(k, ctrl)``, if given, is called before step ``k`` (tests use it to
    put a controller into a chosen state). ``facts``: those of ``cfg`` (the sensor
    chains, the rated operating point), when the caller has them.
    """
    facts = facts_for(cfg) if facts is None else facts
    ts = cfg.ts_s
    n = int(round(scn.duration / ts))
    if probe is not None:
        ctrl.sig = {}
    plant_cfg = dataclasses.replace(cfg.plant, lg_h=cfg.plant.lg_h * scn.lg_scale,
                                    rg_ohm=cfg.plant.rg_ohm * scn.rg_scale, l_h=cfg.plant.l_h * scn.l_scale,
                                    c_f=cfg.plant.c_f * scn.c_scale)
    plant = Plant(plant_cfg, ts, scn.grid_frequency, scn.grid_amplitude, cfg.converter.vdc_v * scn.vdc_scale)
    meas = MeasurementFaults(cfg, seed=int.from_bytes(scn.name.encode()[:8].ljust(8, b"\0"), "little"),
                             facts=facts)
    for ch, pct in scn.sensor_gain_pct:                 # static sensor errors, from t = 0
        meas.gain[CHANNELS.index(ch)] = 1.0 + pct / 100.0
    for ch, lsb in scn.sensor_offset_lsb:
        meas.offset[CHANNELS.index(ch)] = lsb * meas.lsb[CHANNELS.index(ch)]
    static_offset, static_gain = list(meas.offset), list(meas.gain)   # sensor events act on top of them
    ev_at, ev_samples = _schedule(scn, ts)
    # the grid-voltage angle of the power flow is the reference of phi for any
    # PLL (the conventional one locks the PCC voltage to d instead)
    op = facts.operating_point(scn.p_ref)
    phi_ref, target = op.phi_ref_rad, op.i_ref
    i_rated = facts.i_rated_a
    arr = ctrl.arr
    hw_limit = cfg.protection.i_hw_trip_a
    pending = None              # pole voltages for the next period (None: outputs off)
    hw_latched = False          # BKIN seen (BIF latched) until a reset
    ramp_rate = 0.0             # grid frequency ramp [Hz/s], applied every millisecond
    ramp_every = max(1, int(round(1e-3 / ts)))
    sag = {}                    # active sags and swells: event -> factor
    v_nominal = scn.grid_amplitude
    # the loop only appends; the derived signals are computed afterwards, vectorised
    outs = []                   # StepOutput per period
    truth = []                  # (i_a, i_b, vg_a, vg_b, f_grid, vg_amp, phi_ref, id*, iq*, vdc, enabled)
    t0 = time.perf_counter()
    step_report = max(1, n // 100)
    step = ctrl.step
    measure = plant.measure
    advance = plant.advance
    faults_on = meas.active
    k_enable = int(round(scn.enable_t / ts))
    enabled = k_enable <= 0     # the operator enable level
    record = 0                  # the firmware's backup-domain fault record
    prev_state = None
    # the readings of the previous sample (a stuck channel freezes at them)
    i_abc, ig_abc, v_abc = measure()
    vdc_meas = plant.vdc
    # the controller has booted and waits in READY with the enable released, one period
    # before t = 0 (not recorded): it starts only on an enable it has seen released
    step(i_abc, ig_abc, v_abc, 0, vdc_meas)
    for k in range(n):
        if k == k_enable:
            enabled = True
        flags = 0
        release = False             # a `reset` event releases the enable in its period
        evs = ev_at.get(k)
        if evs:
            for action, ev in evs:
                kind, val = ev.kind, ev.value
                start = action == "start"
                if kind == "p_ref":
                    ctrl.set_power(val)
                    op = facts.operating_point(val)
                    phi_ref, target = op.phi_ref_rad, op.i_ref
                elif kind == "grid_frequency":
                    plant.set_frequency(val)
                elif kind == "grid_amplitude":
                    v_nominal = val
                    plant.set_amplitude(val * math.prod(sag.values()))
                elif kind == "grid_phase_jump":
                    plant.phase_jump(val)
                elif kind in ("grid_sag_pct", "grid_swell_pct"):
                    if start:
                        sag[ev] = 1.0 - val / 100.0 if kind == "grid_sag_pct" else 1.0 + val / 100.0
                    else:
                        sag.pop(ev, None)
                    plant.set_amplitude(v_nominal * math.prod(sag.values()))
                elif kind == "grid_frequency_ramp":
                    ramp_rate = val if start else 0.0
                elif kind == "unbalance_pct":
                    plant.set_distortion(unbalance_pct=val)
                elif kind == "harmonics":
                    plant.set_distortion(harmonics=list(val))
                elif kind == "pcc_short_ohm":
                    plant.set_short(val if start else None)
                elif kind == "adc_noise_lsb":
                    meas.noise_lsb = val
                elif kind in ("sensor_offset", "sensor_gain_pct", "sensor_stuck", "sensor_saturate"):
                    ch = CHANNELS.index(val[0] if isinstance(val, tuple) else val)
                    if start and kind == "sensor_stuck":
                        meas.last[0:10] = [*i_abc, *ig_abc, *v_abc, vdc_meas]
                    if kind == "sensor_offset":
                        meas.offset[ch] = static_offset[ch] + (val[1] if start else 0.0)
                    elif kind == "sensor_gain_pct":
                        meas.gain[ch] = static_gain[ch] * (1.0 + val[1] / 100.0 if start else 1.0)
                    elif kind == "sensor_stuck":
                        if start:
                            meas.stuck[ch] = None
                        else:
                            meas.stuck.pop(ch, None)
                    elif start:
                        meas.saturate.add(ch)
                    else:
                        meas.saturate.discard(ch)
                elif kind in ("reset", "ack"):
                    if plant._phase_peak() < hw_limit:
                        hw_latched = False
                    flags |= FLAG_RESET
                    if kind == "reset":
                        release = True      # the operator releases the enable as they acknowledge
                elif kind == "enable":
                    enabled = True
                elif kind == "disable":
                    enabled = False
                elif kind == "mcu_reset":
                    # the reboot clears TIM1 (and its break latch, if the overcurrent is gone);
                    # the PWM stops at once, the backup domain survives
                    if plant._phase_peak() < hw_limit:
                        hw_latched = False
                    pending = None
                    ctrl.mcu_reset(record)
                elif kind == "vdc_v":
                    plant.set_dc_source(val)
            faults_on = meas.active
        if ramp_rate and k % ramp_every == 0:
            plant.set_frequency(plant.f_hz + ramp_rate * ramp_every * ts)
        i_abc, ig_abc, v_abc = measure()
        vdc_true = vdc_meas = plant.vdc
        if faults_on:
            i_abc, ig_abc, v_abc = meas.apply(i_abc, ig_abc, v_abc)
            vdc_meas = meas.apply_vdc(vdc_true)
        if enabled and not release:
            flags |= FLAG_ENABLE
        if hw_latched:
            flags |= FLAG_BREAK
        if on_step is not None:
            on_step(k, ctrl)
        out = step(i_abc, ig_abc, v_abc, flags, vdc_meas)
        if probe is not None:
            probe(ctrl)
        # the backup record: written at a trip, cleared when an acknowledge takes FAULT away
        state = out.state
        if out.fault:
            record = out.fault
        elif record and prev_state == State.FAULT and state != State.FAULT:
            record = 0
        prev_state = state
        x = plant.x
        outs.append(out)
        truth.append((x[0], x[1], x[6], x[7], plant.f_hz, plant.vg_amp, phi_ref, target[0], target[1],
                      vdc_true, 1 if flags & FLAG_ENABLE else 0))
        if advance(None if hw_latched else pending, hw_limit):
            hw_latched = True
        if out.enable and not hw_latched:
            # the pole voltages over the next period, from the DC link at its start
            c1, c2, c3 = out.ccr
            vdc = plant.vdc
            pending = (vdc * (c1 / arr - 0.5), vdc * (c2 / arr - 0.5), vdc * (c3 / arr - 0.5))
        else:
            pending = None
        if progress is not None and k % step_report == 0:
            progress(k / n)
    if progress is not None:
        progress(1.0)
    cols = _columns(ctrl, outs, truth, ts)
    wall = time.perf_counter() - t0
    tripped = bool(np.any(cols["fault"] != 0))
    return RunResult(cfg=cfg, scenario=scn, controller=controller, pll=cfg.pll.kind, data=cols,
                     event_samples=ev_samples, i_rated_a=i_rated, wall_s=wall, tripped=tripped,
                     i_peak_a=max(plant.i_peak, float(np.max(cols["i_phase_peak_a"]))))


def _columns(ctrl, outs, truth, ts) -> dict[str, np.ndarray]:
    """The recorded columns from the per-period outputs and plant truth."""
    n = len(outs)
    tr = np.array(truth, dtype=float).reshape(n, 11)
    o = ctrl.decode(outs)
    th = o["theta"]
    s, c = np.sin(th), np.cos(th)
    # the paper's dq transform: d = sin(th) a - cos(th) b, q = -cos(th) a - sin(th) b
    idt = s * tr[:, 0] - c * tr[:, 1]
    iqt = -c * tr[:, 0] - s * tr[:, 1]
    vgd = s * tr[:, 2] - c * tr[:, 3]
    vgq = -c * tr[:, 2] - s * tr[:, 3]
    phi = np.arctan2(vgq, vgd)
    # the largest of the three converter phase currents at each sample
    ia = tr[:, 0]
    h = 0.5 * np.sqrt(3.0) * tr[:, 1]
    i_phase_peak = np.max(np.abs(np.stack([ia, -0.5 * ia + h, -0.5 * ia - h])), axis=0)
    phi_ref = tr[:, 6]
    err = (phi - phi_ref + np.pi) % (2 * np.pi) - np.pi
    cols = {
        "t_s": np.arange(n) * ts,
        "phi_err_deg": np.degrees(err),
        "phi_deg": np.degrees(phi),
        "phi_ref_deg": np.degrees(phi_ref),
        "id_a": idt, "iq_a": iqt,
        "id_ref_a": o["id_ref"], "iq_ref_a": o["iq_ref"],
        "id_target_a": tr[:, 7], "iq_target_a": tr[:, 8],
        "f_hat_hz": o["f_hat"], "vg_hat_v": o["vg_hat"],
        "f_true_hz": tr[:, 4], "vg_true_v": tr[:, 5],
        "e_phi_deg": np.degrees(o["e_phi"]),
        "ccr1": o["ccr"][:, 0], "ccr2": o["ccr"][:, 1], "ccr3": o["ccr"][:, 2],
        "state": o["state"], "enable": o["enable"], "fault": o["fault"], "saturated": o["saturated"],
        "i_phase_peak_a": i_phase_peak,
        "sync_tries": o["sync_tries"],
        "vdc_v": tr[:, 9],
        "enabled": tr[:, 10],
        "zg_state": o["zg_state"], "rg_hat_ohm": o["rg_hat"], "lg_hat_h": o["lg_hat"],
    }
    assert set(cols) == set(COLUMNS)
    return cols


def terminal_progress(label: str) -> Callable[[float], None] | None:
    """A progress callback that draws a bar on stderr, or None when not a terminal."""
    if not sys.stderr.isatty():
        return None

    def cb(frac: float) -> None:
        width = 30
        fill = int(frac * width)
        sys.stderr.write(f"\r{label} [{'#' * fill}{'.' * (width - fill)}] {frac * 100:5.1f}%")
        if frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()
    return cb
