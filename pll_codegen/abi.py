"""The controller's binary interface, in one table.

Everything the generated C, the host builds and the Python models must agree on
about the controller's data is stated here once, and derived everywhere else:

* the state machine's codes (:data:`STATES`), the input flags (:data:`FLAGS`),
  the fault bits with their names (:data:`FAULTS`), the telemetry words
  (:data:`TELEMETRY`);
* the input and output structs (:data:`INPUT`, :data:`OUTPUT`) and the state
  (:data:`STATE`: every field with its C type, size, unit, format and reset
  values);

from which come ``pllc_controller.h`` (:mod:`pll_codegen.emit`), the cffi
declaration of the SIL (:func:`cdef`), the ``struct`` layouts of the PIL
(:func:`struct_format`), the golden model's state (:mod:`pll_codegen.fixed_model`)
and the reset functions ``ctrl_init`` and ``reset_observer``
(:func:`reset_source`, printed to C and run in Python like the rest of the
integer step, :mod:`pll_codegen.integer_step`).

This module is data: it imports nothing of the project (the bottom of the
layers, ``docs/architecture.md``).
"""
from __future__ import annotations

from typing import NamedTuple

__all__ = ["STATES", "STATE_CODES", "ZG_STATES", "FLAGS", "FLAG_BITS", "FAULTS", "FAULT_BITS", "FAULT_NAMES", "TELEMETRY",
           "Field", "INPUT", "OUTPUT", "STATE", "STATE_SIZE", "cdef", "struct_format", "reset_source",
           "enum_constants", "C_TYPES"]

#: the start-up state machine: (name, meaning); the code is the index
STATES = (
    ("INIT", "outputs off; the converter-current zero codes are measured"),
    ("SYNC", "outputs off; the observer and PLL run until the angle is locked"),
    ("RUN", "locked; the current loop runs and the outputs are on"),
    ("FAULT", "outputs off; latched until a fault acknowledge (CTRL_IN_RESET) with no fault present"),
    ("READY", "outputs off, nothing measured: the state after any reset, waiting for an enable"),
    ("STOP", "disabled in RUN: the current references ramp down, then the outputs go off (READY)"),
)
STATE_CODES = {name: code for code, (name, _) in enumerate(STATES)}

#: ctrl_input_t.flags: (name, bit, meaning)
FLAGS = (
    ("BREAK", 0, "hardware break (BKIN, TLC372) seen"),
    ("RESET", 1, "fault acknowledge: FAULT -> READY when no fault is present"),
    ("ENABLE", 2, "operator enable (level): READY -> INIT -> SYNC -> RUN; cleared: RUN -> STOP -> READY"),
    ("OBS_LATE", 3, "the observer task of the last request (ctrl_observe) has not finished"),
)
FLAG_BITS = {name: 1 << bit for name, bit, _ in FLAGS}

#: ctrl_output_t.fault: (name, bit, meaning); the names are those of metrics.json
FAULTS = (
    ("overcurrent", 0, "a converter-current code outside the software trip window"),
    ("break", 1, "the hardware break input (TLC372 comparator) fired"),
    ("overvoltage", 2, "|v_pcc| above protection.v_max_v"),
    ("undervoltage", 3, "|v_pcc| below protection.v_min_v for v_min_s, or below v_short_v"),
    ("lost_lock", 4, "phase error or estimates out of bounds for startup.lost_lock_s in RUN"),
    ("sync_failed", 5, "startup.sync_tries synchronisation attempts without a lock"),
    ("dc_overvoltage", 6, "Vdc above protection.vdc_max_v"),
    ("dc_undervoltage", 7, "Vdc below protection.vdc_min_v in SYNC or RUN"),
    ("sensor_offset", 8, "a calibrated converter-current zero code outside protection.offset_window_lsb"),
    ("current_sum", 9, "|ia + ib + ic| above protection.i_sum_a for protection.i_sum_s (a stuck sensor)"),
    ("grid_overcurrent", 10, "a grid-current code beyond protection.ig_trip_a from its zero"),
    ("grid_overvoltage", 11, "the grid-code over-voltage stages (protection.ov1/ov2)"),
    ("grid_undervoltage", 12, "the grid-code under-voltage stages (protection.uv1/uv2)"),
    ("overfrequency", 13, "the grid-code over-frequency stages (protection.of1/of2)"),
    ("underfrequency", 14, "the grid-code under-frequency stages (protection.uf1/uf2)"),
    ("rocof", 15, "|df/dt| of f_hat above protection.rocof_hz_s for protection.rocof_s"),
    ("mcu_fault", 16, "a processor fault (HardFault, MemManage, BusFault, UsageFault) reset the MCU"),
    ("watchdog", 17, "the independent watchdog reset the MCU"),
    ("observer_overrun", 18, "the observer task (ctrl_observe) had not finished when its result was due"),
)
FAULT_BITS = {name: 1 << bit for name, bit, _ in FAULTS}
#: fault bit -> name
FAULT_NAMES = {1 << bit: name for name, bit, _ in FAULTS}

#: ctrl_output_t.telemetry words: (index, name, format)
TELEMETRY = (
    (0, "f_hat", "Hz, Q16"),
    (1, "vg_hat", "V, Q16"),
    (2, "e_phi", "rad, signed binary angle (2^32 = 2 pi)"),
    (3, "theta", "rad, binary angle of this sample's frame"),
    (4, "id_ref", "A, Q16"),
    (5, "iq_ref", "A, Q16"),
    (6, "saturated", "1 when the voltage command was limited"),
    (7, "sync_tries", "synchronisation attempts since the last start"),
    (8, "vdc", "V, Q16 (the measured DC-link voltage)"),
    (9, "id", "A, Q16 (the converter current, d, in the controller's frame)"),
    (10, "iq", "A, Q16 (the converter current, q)"),
    (11, "zg_state", "the grid-impedance identification's outcome, CTRL_ZG_*"),
    (12, "rg_hat", "ohm, Q16 (the grid resistance in use: configured until identified)"),
    (13, "lg_hat", "H, Q24 (the grid inductance in use)"),
)

#: the grid-impedance identification's outcome (zg_state): (name, meaning); the code is the index
ZG_STATES = (
    ("configured", "the configured rg and Lg in use: identification off, or no window has run yet"),
    ("identifying", "the first window since the cold start is running (the configured values in use)"),
    ("identified", "a window fitted: its rg and Lg correct the observer's estimate until the next start"),
    ("unexcited", "the last window's current changed too little to tell the grid voltage from the impedance"),
    ("misfit", "the last window's residual was too large (the grid was disturbed in it)"),
    ("out_of_range", "the last window's fit lay beyond zg.max_ratio of the configured values"),
)


class Field(NamedTuple):
    """One member of a struct: its C type, element count, unit and format, and for the
    state its reset values (a number or the name of a constant of ``pllc_params.h``,
    one per element) and the reset that sets it (``"cold"``: ctrl_init only; ``"observer"``: also every restart of the
    synchronisation; ``"task"``: by the observer task, on a request that says restart)."""
    name: str
    ctype: str
    n: int
    unit: str
    fmt: str
    doc: str
    reset: tuple = (0,)
    group: str = "cold"

    def comment(self) -> str:
        tail = ", ".join(x for x in (self.unit, self.fmt) if x)
        return f"{self.doc} [{tail}]" if tail else self.doc


#: C type -> (struct module code, size in bytes); a C type's alignment is its size
C_TYPES = {"uint8_t": ("B", 1), "uint16_t": ("H", 2), "int32_t": ("i", 4), "uint32_t": ("I", 4),
           "pllc_bam32_t": ("I", 4), "int64_t": ("q", 8)}

INPUT = (
    Field("i_abc", "uint16_t", 3, "ADC code", "", "converter current a, b, c"),
    Field("ig_abc", "uint16_t", 3, "ADC code", "", "grid current a, b, c"),
    Field("v_abc", "uint16_t", 3, "ADC code", "", "PCC voltage a, b, c"),
    Field("vdc", "uint16_t", 1, "ADC code", "", "DC-link voltage"),
    Field("flags", "uint32_t", 1, "", "", "CTRL_IN_*"),
)

OUTPUT = (
    Field("ccr", "uint16_t", 3, "timer counts", "[0, ARR]", "TIM1 CCR1..3, active at the next update"),
    Field("enable", "uint8_t", 1, "", "", "1: outputs on (MOE)"),
    Field("state", "uint8_t", 1, "", "", "CTRL_STATE_*"),
    Field("observe", "uint8_t", 1, "", "", "1: run ctrl_observe once before the next ctrl_step's due period "
          "(the observer task: the firmware pends PendSV)"),
    Field("fault", "uint32_t", 1, "", "", "CTRL_FAULT_*"),
    Field("telemetry", "int32_t", len(TELEMETRY), "", "", "CTRL_TEL_*"),
)

_O = "observer"
_T = "task"
#: ctrl_state_t, in this order everywhere (FixedController.state_tuple, the PIL's reads)
STATE = (
    Field("theta", "pllc_bam32_t", 1, "rad", "binary angle", "frame angle"),
    Field("u1", "int32_t", 1, "rad/s", "Q(F_U1)", "PLL output dtheta/dt", ("U1_FF",), _O),
    Field("xi_pll", "int32_t", 1, "rad/s", "Q(F_U1)", "PLL integrator", (0,), _O),
    # the observer task's own state (ctrl_observe; reset by it when the request says restart)
    Field("zs", "int32_t", 2, "A", "Q(F_Z)", "dynamic extension z, stationary frame", (0, 0), _T),
    Field("fz_prev", "int32_t", 2, "V/H", "Q(F_FZ)", "previous (v - rg ig)/Lg", (0, 0), _T),
    Field("started", "int32_t", 1, "", "", "1 once the observer has run", (0,), _T),
    Field("f_y", "int32_t", 4, "A", "Q(F_I)", "F[y12]: output d, q; previous input d, q", (0,) * 4, _T),
    Field("f_g", "int32_t", 4, "A/s", "Q(F_G)", "F[g]", (0,) * 4, _T),
    Field("f_w", "int32_t", 4, "A", "Q(F_W)", "F[w]", (0,) * 4, _T),
    Field("f_phi", "int32_t", 4, "", "Q30", "F[cos theta], F[sin theta]", (0,) * 4, _T),
    Field("r", "int32_t", 4, "", "Q(F_R)", "information matrix a, b, c, d", ("R0", 0, 0, "R0"), _T),
    Field("th", "int32_t", 3, "1/s, A/s", "Q(F_TH)", "theta_hat = [w, c1, c2]", ("TH0_W", 0, 0), _T),
    Field("psc", "int32_t", 8, "V, A", "Q(F_V), Q(F_I)", "the positive-sequence filter: v's output and previous "
          "input (re, im, re, im), then ig's; the task's, set at its first run after a restart (psc_start), "
          "so reset by ctrl_init only", (0,) * 8),
    Field("th0_lp", "int32_t", 1, "1/s", "Q(F_TH)", "low-pass of theta_hat[0] (its slope, for the lag compensation "
          "of the positive-sequence filter)", ("TH0_W",), _T),
    # the grid-impedance identification: the identified values (ctrl_init only), then its window (the task's)
    Field("zg_state", "int32_t", 1, "", "", "CTRL_ZG_*: the identification's outcome"),
    Field("zg_k", "int32_t", 2, "1/s", "Q(F_ZK)", "the correction: (rg - rg0) / Lg0, w_f (Lg - Lg0) / Lg0", (0, 0)),
    Field("zg_rg", "int32_t", 1, "ohm", "Q16", "rg in use", ("ZG_RG_INIT",)),
    Field("zg_lg", "int32_t", 1, "H", "Q24", "Lg in use", ("ZG_LG_INIT",)),
    Field("zg_wf", "int32_t", 1, "rad/s", "Q(F_TH)", "the frame's frequency (theta_hat[0] low-passed)", ("TH0_W",), _T),
    Field("zg_th", "pllc_bam32_t", 1, "rad", "binary angle", "the frame's angle", (0,), _T),
    Field("zg_n", "int32_t", 1, "runs", "", "runs into the window; -1: not started, ZG_N + 1: identified",
          (-1,), _T),
    # the filters and the sums: set where a window starts (zg_n -1 and 0), so ctrl_init's reset
    # alone (the task's would be a memset, a loop the static bound cannot bound)
    Field("zg_fv", "int32_t", 6, "V", "Q(F_V)", "v in the frame through the three lags (re, im of each)",
          (0,) * 6),
    Field("zg_fi", "int32_t", 6, "A", "Q(F_I)", "ig in the frame through the three lags", (0,) * 6),
    Field("zg_a", "int64_t", 6, "V^2", "Q(2 F_ZG - ZG_SA)", "the window's sums A11 A12 A13 A22 A23 A33",
          (0,) * 6),
    Field("zg_b", "int64_t", 3, "V^2", "Q(2 F_ZG - ZG_SA)", "the window's sums b1 b2 b3", (0,) * 3),
    Field("zg_yy", "int64_t", 1, "V^2", "Q(2 F_ZG - ZG_SA)", "the window's sum |y|^2", (0,)),
    Field("res", "int32_t", 3, "rad, Hz, V", "binary angle, Q16, Q16", "the task's result: e_phi, f_hat, vg_hat",
          (0, "F_NOM_Q16", 0)),
    # the request (ctrl_step writes it in a due period, when the task has finished; the task reads it)
    Field("in_vg", "int32_t", 4, "V, A", "Q(F_V), Q(F_I)", "request: v and ig, stationary frame "
          "(alpha, beta)", (0,) * 4),
    Field("in_sc", "int32_t", 2, "", "Q30", "request: sin, cos of the frame angle", (0, 0)),
    Field("in_u1", "int32_t", 1, "rad/s", "Q(F_U1)", "request: the PLL's frequency"),
    Field("in_ref", "pllc_bam32_t", 1, "rad", "binary angle", "request: the grid-voltage angle reference"),
    Field("in_restart", "int32_t", 1, "", "", "request: 1 = reset the task's state first"),
    Field("in_run", "int32_t", 1, "", "", "request: 1 = the step is in RUN (the identification's windows)"),
    # ctrl_step's side of the hand-off
    Field("obs_phase", "int32_t", 1, "periods", "", "periods since the last due period (0: due)"),
    Field("obs_pending", "int32_t", 1, "", "", "1: a request is out; its result is read at the next due period",
          (0,), _O),
    Field("obs_restart", "int32_t", 1, "", "", "1: the next request restarts the task", (1,), _O),
    Field("obs_hold", "int32_t", 3, "rad, Hz, V", "binary angle, Q16, Q16", "the result in use: e_phi, f_hat, "
          "vg_hat (until the next due period)", (0, "F_NOM_Q16", 0), _O),
    Field("xi", "int32_t", 2, "V", "Q(F_U)", "current-PI integrators d, q", (0, 0)),
    Field("ramp", "int32_t", 1, "", "Q31", "reference ramp"),
    Field("state", "int32_t", 1, "", "", "CTRL_STATE_*", ("STATE_READY",)),
    Field("fault", "int32_t", 1, "", "", "latched CTRL_FAULT_* bits"),
    Field("count", "int32_t", 1, "samples", "", "samples in this state"),
    Field("lock_count", "int32_t", 1, "samples", "", "SYNC: samples locked; RUN: samples out of lock"),
    Field("lock_sum", "int32_t", 1, "rad", "binary angle >> LOCK_SHIFT", "SYNC: the lock window's sum of e"),
    Field("ref_id", "int32_t", 1, "A", "Q(F_I)", "d current reference", ("ID_REF",)),
    Field("ref_iq", "int32_t", 1, "A", "Q(F_I)", "q current reference", ("IQ_REF",)),
    Field("ref_phi", "pllc_bam32_t", 1, "rad", "binary angle", "grid-voltage angle reference", ("PHIREF",)),
    Field("cal_sum", "uint32_t", 3, "ADC code", "", "INIT: sums of the converter-current codes (a, b, c)",
          (0, 0, 0), _O),
    Field("off16", "int32_t", 3, "ADC code", "Q4",
          "converter-current zero codes (configured, or calibrated in INIT)", ("I_OFF16",) * 3),
    Field("uv_count", "int32_t", 1, "samples", "", "RUN: samples under-voltage; SYNC: samples with estimates "
          "out of bounds"),
    Field("dc", "int32_t", 4, "A, V", "Q(F_I), Q(F_V)", "DC estimates of ig, v (alpha, beta)", (0,) * 4),
    Field("sync_tries", "int32_t", 1, "", "", "synchronisation attempts since the last start (READY -> INIT)"),
    Field("armed", "int32_t", 1, "", "", "1: the enable has been seen released in READY, so an enable starts "
          "(0 after ctrl_init and after an acknowledge with the enable held)"),
    Field("trip_lo", "int32_t", 3, "ADC code", "", "software overcurrent window's lowest code, per phase "
          "(around the configured or calibrated zero)", ("I_TRIP_LO",) * 3),
    Field("zero16", "int32_t", 1, "ADC code", "Q4", "the sum of the three converter-current zero codes",
          ("I_ZERO16",)),
    Field("prot", "int32_t", 16, "ticks", "", "slow checks' counters (ov1 ov2 uv1 uv2 of1 of2 uf1 uf2 rocof, "
          "current sum, -, grid overcurrent, phase error, estimates out of bounds, under-voltage, DC "
          "under-voltage)", (0,) * 16),
    Field("kg", "int32_t", 1, "counts/V", "CCR_V's k / 2", "compare-value gain at the measured Vdc "
          "(CCR_K VDC_NOM / max(Vdc, floor) / 2)", ("KG0",)),
    Field("prot_k", "int32_t", 1, "", "", "the grid-code stage checked in this sample"),
    Field("rocof_n", "int32_t", 1, "ticks", "", "ticks into the ROCOF window (from -ROCOF_W: the priming "
          "window after RUN's entry, set outside RUN and STOP)"),
    Field("f_sum", "int32_t", 1, "Hz", "Q(16 - ROCOF_SH)", "the ROCOF window's sum of f_hat - F_NOM so far"),
    Field("f_prev", "int32_t", 1, "Hz", "Q(16 - ROCOF_SH)", "the previous ROCOF window's sum of f_hat - F_NOM"),
    # the baselines' detectors (pll_codegen.detectors)
    Field("ds", "int32_t", 4, "V", "Q(F_V)", "DDSRF: the low-passed decoupled positive (re, im) and negative "
          "(re, im) frames' voltages", (0,) * 4, _O),
    Field("sg", "int32_t", 4, "V", "Q(F_V)", "DSOGI: the SOGIs' in-phase and quadrature outputs, alpha then beta",
          (0,) * 4, _O),
)
#: number of int32 words in the flattened state
STATE_SIZE = sum(f.n for f in STATE)


def _check() -> None:
    for table in (INPUT, OUTPUT, STATE):
        names = [f.name for f in table]
        assert len(set(names)) == len(names), names
        for f in table:
            assert f.ctype in C_TYPES, f
            assert len(f.reset) in (1, f.n), f
    bits = [b for _, b, _ in FAULTS]
    assert len(set(bits)) == len(bits)
    assert [i for i, _, _ in TELEMETRY] == list(range(len(TELEMETRY)))
    tel = next(f for f in OUTPUT if f.name == "telemetry")
    assert tel.n == len(TELEMETRY)


_check()


def enum_constants() -> dict[str, int]:
    """The named codes as the integer step spells them (``STATE_INIT``, ``FAULT_LOST_LOCK``,
    ``IN_BREAK``, ``TEL_F_HAT``); the C names are ``CTRL_`` + these."""
    out = {f"STATE_{name}": code for name, code in STATE_CODES.items()}
    out.update({f"FAULT_{name.upper()}": bit for name, bit in FAULT_BITS.items()})
    out.update({f"IN_{name}": bit for name, bit in FLAG_BITS.items()})
    out.update({f"TEL_{name.upper()}": idx for idx, name, _ in TELEMETRY})
    out.update({f"ZG_{name.upper()}": code for code, (name, _) in enumerate(ZG_STATES)})
    return out


def _c_struct(tag: str | None, name: str, fields, plain: bool) -> str:
    lines = [f"typedef struct {tag + ' ' if tag else ''}{{"]
    for f in fields:
        t = "uint32_t" if plain and f.ctype == "pllc_bam32_t" else f.ctype
        lines.append(f"    {t} {f.name}{f'[{f.n}]' if f.n > 1 else ''};")
    lines.append(f"}} {name};")
    return "\n".join(lines)


def cdef() -> str:
    """The cffi declaration of the controller's types and functions (no pllc_ typedefs)."""
    return "\n".join([
        _c_struct(None, "ctrl_input_t", INPUT, True),
        _c_struct(None, "ctrl_output_t", OUTPUT, True),
        _c_struct("ctrl_state", "ctrl_state_t", STATE, True),
        "void ctrl_init(ctrl_state_t *s);",
        "void ctrl_set_reference(ctrl_state_t *s, int32_t id_ref, int32_t iq_ref, uint32_t phi_ref);",
        "void ctrl_step(ctrl_state_t *s, const ctrl_input_t *in, ctrl_output_t *out);",
        "void ctrl_observe(ctrl_state_t *s);",
        "void ctrl_latch(ctrl_state_t *s, uint32_t fault);",
        ""])


def struct_format(fields) -> str:
    """The little-endian ``struct`` format of a C struct of ``fields`` with natural alignment
    (the AAPCS and the host ABI agree for these types), including the tail padding."""
    fmt, off, align = "<", 0, 1
    for f in fields:
        code, size = C_TYPES[f.ctype]
        pad = -off % size
        if pad:
            fmt += f"{pad}x"
            off += pad
        fmt += f"{f.n if f.n > 1 else ''}{code}"
        off += size * f.n
        align = max(align, size)
    pad = -off % align
    return fmt + (f"{pad}x" if pad else "")


def _value(v) -> str:
    return str(v) if isinstance(v, int) else (v if v.startswith("STATE_") else f"P.{v}")


def _assignments(fields) -> list[str]:
    out = []
    for f in fields:
        vals = f.reset * f.n if len(f.reset) == 1 and f.n > 1 else f.reset
        if f.n == 1:
            out.append(f"    s.{f.name} = {_value(vals[0])}")
        elif len(set(vals)) == 1:
            out.append(f"    for k in range({f.n}):")
            out.append(f"        s.{f.name}[k] = {_value(vals[0])}")
        else:
            out.extend(f"    s.{f.name}[{k}] = {_value(v)}" for k, v in enumerate(vals))
    return out


def reset_source() -> str:
    """``reset_observer``, ``reset_task`` and ``ctrl_init`` in the integer step's language,
    from :data:`STATE`."""
    obs = [f for f in STATE if f.group == "observer"]
    task = [f for f in STATE if f.group == "task"]
    cold = [f for f in STATE if f.group == "cold"]
    return "\n".join([
        "def reset_observer(s: State):",
        '    """The PLL integrator to its initial value, the calibration sums to zero, the',
        '    observer\'s result in use to its default, and the next request to the observer task',
        '    a restart (every restart of the synchronisation)."""',
        *_assignments(obs),
        "",
        "",
        "def reset_task(s: State):",
        '    """The observer task\'s state (the dynamic extension, the filters, the least',
        '    squares) to its initial values: ctrl_observe, on a request that says restart."""',
        *_assignments(task),
        "",
        "",
        "@public",
        "def ctrl_init(s: State):",
        '    """Cold start: state READY, the references of the configured operating point."""',
        *_assignments(cold),
        "    reset_observer(s)",
        "    reset_task(s)",
        ""])
