"""Typed, validated converter configuration.

The configuration is a TOML file with one table per section below. Every
field carries its unit in its name (``l_h`` is in henry, ``f_pwm_hz`` in
hertz) and in its documentation. A user file only needs the fields that
differ from the embedded default (the paper's converter); it is merged onto
the default, and every key is checked: an unknown key, a wrong type or a
value out of range raises :class:`ConfigError`, which names the field, the
value and the reason.

Examples
--------
>>> cfg = load_config()
>>> cfg.plant.lg_h
0.282
>>> cfg.converter.f_pwm_hz
30000.0
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

__all__ = [
    "ConfigError",
    "PRESETS",
    "with_preset",
    "PRESET_F_BASE",
    "GRID_CODE_FIELDS",
    "grid_code_values",
    "VdcSensorConfig",
    "Config",
    "PlantConfig",
    "GridConfig",
    "ConverterConfig",
    "ReferenceConfig",
    "PllConfig",
    "LsConfig",
    "ZgConfig",
    "CurrentConfig",
    "StartupConfig",
    "EnvelopeConfig",
    "ProtectionConfig",
    "VoltageSensorConfig",
    "CurrentSensorConfig",
    "AdcConfig",
    "BoardConfig",
    "BudgetConfig",
    "PLL_KINDS",
    "BASELINE_KINDS",
    "pi_from_bandwidth",
    "pll_bandwidth_hz",
    "scaled_gains",
    "default_config_text",
    "load_config",
    "config_from_dict",
    "config_to_toml",
    "with_overrides",
    "read_toml",
]

PLL_KINDS = ("adaptive_atan", "adaptive_srf", "conventional_atan", "conventional_srf", "srf", "ddsrf", "dsogi")
#: the industry's PLLs on the PCC voltage (the baselines): an SRF detector on the voltage, on its
#: positive sequence from the decoupled double frame (DDSRF) or from two second-order generalised
#: integrators (DSOGI); their PI comes from ``pll.bandwidth_hz`` (``Config.pll_gains``)
BASELINE_KINDS = ("srf", "ddsrf", "dsogi")


def pi_from_bandwidth(bandwidth_hz: float, zeta: float) -> tuple[float, float]:
    """(Kp, Ki) of the PLL's PI for a closed-loop -3 dB bandwidth [Hz] and damping ratio
    (the loop's linear model: phase in, phase out, (s Kp + Ki) / (s^2 + s Kp + Ki))."""
    a = 1.0 + 2.0 * zeta * zeta
    wn = 2.0 * math.pi * bandwidth_hz / math.sqrt(a + math.sqrt(a * a + 1.0))
    return 2.0 * zeta * wn, wn * wn


def scaled_gains(cfg: "Config", scale: float) -> dict:
    """The pll overrides that multiply the PLL's gains (``Config.pll_gains``) by ``scale``: Kp and
    Ki as numbers, the bandwidth cleared (a scaled PI is no longer the bandwidth's design)."""
    kp, ki = cfg.pll_gains
    return {"kp": kp * scale, "ki": ki * scale, "bandwidth_hz": 0.0}


def pll_bandwidth_hz(kp: float, ki: float) -> float:
    """The closed-loop -3 dB bandwidth [Hz] of the PLL's PI (Kp, Ki): the inverse of
    :func:`pi_from_bandwidth`."""
    wn = math.sqrt(ki)
    zeta = kp / (2.0 * wn)
    a = 1.0 + 2.0 * zeta * zeta
    return wn * math.sqrt(a + math.sqrt(a * a + 1.0)) / (2.0 * math.pi)


class ConfigError(ValueError):
    """A configuration or scenario value is unacceptable.

    ``str(err)`` is one line: ``<field> = <value>: <reason>``.
    """

    def __init__(self, field_name: str, value: Any, reason: str):
        self.field = field_name
        self.value = value
        self.reason = reason
        # one line whatever the input holds: keys and reasons escaped, long values cut
        one = lambda t: t if t.isprintable() else t.encode("unicode_escape").decode("ascii")  # noqa: E731
        try:
            v = repr(value)
        except RecursionError:
            v = "<nested too deeply>"
        v = v if len(v) <= 200 else v[:197] + "..."
        super().__init__(f"{one(str(field_name))} = {one(v)}: {one(str(reason))}")


# --- field helpers -----------------------------------------------------------------

def _f(default, unit: str, doc: str, *, gt=None, ge=None, lt=None, le=None, choices=None):
    """A configuration field with its unit, documentation and bounds."""
    meta = {"unit": unit, "doc": doc, "gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices}
    return field(default=default, metadata=meta)


def _check_field(name: str, value: Any, f: dataclasses.Field) -> Any:
    m = f.metadata
    default = f.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(name, value, "must be true or false")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(name, value, f"must be a number [{m['unit']}]")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(name, value, "must be finite")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(name, value, f"must be an integer [{m['unit']}]")
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(name, value, "must be a string")
    unit = f" [{m['unit']}]" if m["unit"] else ""
    if m["choices"] is not None and value not in m["choices"]:
        raise ConfigError(name, value, "must be one of " + ", ".join(map(str, m["choices"])))
    if m["gt"] is not None and not value > m["gt"]:
        raise ConfigError(name, value, f"must be > {m['gt']}{unit}")
    if m["ge"] is not None and not value >= m["ge"]:
        raise ConfigError(name, value, f"must be >= {m['ge']}{unit}")
    if m["lt"] is not None and not value < m["lt"]:
        raise ConfigError(name, value, f"must be < {m['lt']}{unit}")
    if m["le"] is not None and not value <= m["le"]:
        raise ConfigError(name, value, f"must be <= {m['le']}{unit}")
    return value


# --- sections -----------------------------------------------------------------------

@dataclass(frozen=True)
class PlantConfig:
    """LC filter and Thevenin grid impedance (paper, Tables I and II; docs/design.md, "Plant and operating point")."""
    l_h: float = _f(9.5e-3, "H", "converter-side filter inductance L", gt=0.0, ge=1e-5, le=1.0)  # bounds: 10 uH..1 H, filter chokes of 100 W..1 MW converters; beyond, the 30 kHz loop has no stable gain and expm under/overflows
    r_ohm: float = _f(0.64, "ohm", "resistance of L", ge=0.0, le=100.0)  # bounds: a choke of more than 100 ohm is no filter
    c_f: float = _f(4.6e-6, "F", "filter capacitance C (per phase, star)", gt=0.0, ge=1e-9, le=1e-2)  # bounds: 1 nF..10 mF (film/electrolytic range)
    lg_h: float = _f(0.282, "H", "grid inductance Lg (known to the observer)", gt=0.0, ge=1e-6, le=10.0)  # bounds: stiff grid (1 uH) to 35 x this weak grid
    rg_ohm: float = _f(12.8, "ohm", "grid resistance rg (known to the observer)", ge=0.0, le=1000.0)  # bounds: 78 x the paper's weak grid; more carries no power
    dc_source_ohm: float = _f(0.5, "ohm", "internal resistance of the DC source feeding the DC link", ge=0.0, le=1000.0)  # bounds: a source of more than 1 kohm carries no power
    dc_link_f: float = _f(1e-3, "F", "DC-link capacitance", gt=0.0, ge=1e-6, le=10.0)  # bounds: 1 uF film to 10 F of electrolytics


@dataclass(frozen=True)
class GridConfig:
    """Nominal grid, used for the power-flow references."""
    f_hz: float = _f(50.0, "Hz", "nominal grid frequency", gt=1.0, lt=1000.0, ge=10.0, le=400.0)  # bounds: 16.7 Hz rail to 400 Hz aircraft grids
    vg_v: float = _f(310.2687, "V", "nominal grid voltage amplitude (phase peak)", gt=0.0, ge=1.0, le=2e4)  # bounds: 1.5 vg in Q16 must fit an int32 (VG_HI_Q16: 21845 V)


@dataclass(frozen=True)
class ConverterConfig:
    """DC link and switching."""
    vdc_v: float = _f(700.0, "V", "DC-link voltage (not given by the paper)", gt=0.0, le=2000.0)  # bounds: 2 kV, above the 1700 V device class of two-level converters
    vdc_floor_v: float = _f(360.0, "V", "the modulator's Vdc feed-forward never divides by less than this", gt=0.0, le=2000.0)  # bounds: as vdc_v
    f_pwm_hz: float = _f(30000.0, "Hz", "PWM frequency = control (ISR) rate", ge=1000.0, le=200000.0)
    modulation: str = _f("minmax", "", "zero-sequence injection: 'minmax' (reach Vdc/sqrt3) or 'sine' (Vdc/2)",
                         choices=("minmax", "sine"))
    delay_comp: bool = _f(True, "", "advance the output angle by 1.5 periods (computation + PWM delay)")


@dataclass(frozen=True)
class ReferenceConfig:
    """Power-flow references, computed once at nominal parameters."""
    p_ref_w: float = _f(600.0, "W", "active power delivered at the PCC", ge=0.0, le=1e6)  # bounds: 1 MW; the current sensor and the trip set the real limit
    v_ref_v_ll_rms: float = _f(380.0, "V", "PCC voltage, line-to-line RMS (380 V = 310.27 V phase peak)", gt=0.0, le=2.4e4)  # bounds: a phase peak within grid.vg_v's
    q_max_var: float = _f(100.0, "var", "largest |Q| the operator link's set_power takes (in this weak grid "
                          "100 var moves the PCC voltage by about 5 %)", ge=0.0, le=1e6)  # bounds: as p_ref_w


@dataclass(frozen=True)
class PllConfig:
    """PLL kind and PI gains (paper: Kp = 200, Ki = 5000)."""
    kind: str = _f("adaptive_atan", "", "adaptive_atan, adaptive_srf (the paper's adaptive PLL, ATAN or SRF "
                   "detector), conventional_atan, conventional_srf (the paper's PLL on the PCC voltage), or the "
                   "industry's baselines on the PCC voltage: srf, ddsrf, dsogi", choices=PLL_KINDS)
    kp: float = _f(200.0, "rad/s per rad", "proportional gain", gt=0.0, ge=1e-3, le=1e6)  # bounds: below 1e-3 it never locks; above, the loop check refuses
    ki: float = _f(5000.0, "rad/s^2 per rad", "integral gain", gt=0.0, ge=1e-3, le=1e9)  # bounds: as kp
    feedforward: bool = _f(True, "", "add the nominal grid frequency to u1 (cuts cold-start lock ~165 -> ~16 ms)")
    bandwidth_hz: float = _f(0.0, "Hz", "closed-loop -3 dB bandwidth of the PLL's PI (Kp = 2 zeta wn, Ki = wn^2); "
                             "0: use kp and ki as given. With a bandwidth, every kind takes its gains from it "
                             "(the baselines srf, ddsrf, dsogi are refused without one when kp, ki are unstable "
                             "in the weak grid)", ge=0.0, le=500.0)  # bounds: 500 Hz is fs/60, far beyond any stable PLL
    damping: float = _f(0.7071, "", "damping ratio zeta of the PI designed from bandwidth_hz", ge=0.3, le=3.0)


@dataclass(frozen=True)
class LsConfig:
    """GPEBO filter and least squares with forgetting (paper: 1000, 600, 500, 100, 1)."""
    lambda_rad_s: float = _f(1000.0, "rad/s", "pole of F(p) = lambda/(p + lambda)", gt=0.0, ge=1.0)  # bounds: below 1 rad/s F(p) forgets nothing in a run; above: Nyquist (cross check)
    alpha: float = _f(600.0, "1/s", "adaptation gain alpha", gt=0.0, le=1e6)  # bounds: numerics of the Q formats of R
    beta: float = _f(500.0, "1/s", "forgetting rate beta", ge=0.0, le=1e5)  # bounds: lam = exp(-beta Ts) must stay a Q32 factor
    m: float = _f(100.0, "", "bound M on the gain ||F||", gt=0.0, ge=1e-3, le=1e6)  # bounds: numerics of I/M in the information form
    f0: float = _f(1.0, "", "initial gain F(0) = I/f0", gt=0.0, ge=1e-6, le=1e6)  # bounds: numerics of R(0) = f0 I
    dc_block_rad_s: float = _f(10.0, "rad/s", "corner of the DC-rejecting stage on the observer's voltage and "
                               "grid-current inputs (0: off); its phase lead is compensated", ge=0.0, le=50.0)
    psc_rad_s: float = _f(0.0, "rad/s", "bandwidth of the positive-sequence filter on the observer's inputs "
                          "(a complex first-order filter with a null at the negative sequence of f_nom; its phase, "
                          "gain and group delay are compensated; 200 rejects unbalance; 0: off, the paper's "
                          "observer)", ge=0.0, le=600.0)  # bounds: above 600 rad/s the filter amplifies the 5th to 13th harmonics, and its gain g (about a / 2 w0) leaves the Q31 range near 2 w0
    decimation: int = _f(2, "", "the observer and the least squares run every N-th PWM period (the adaptive PLLs), "
                         "in a task below the control interrupt (the firmware's PendSV); their result is "
                         "used N periods after its sample", ge=1, le=8)  # bounds: 8 keeps f_pwm/N above 3.75 kHz at 30 kHz, 75 samples per grid period


@dataclass(frozen=True)
class ZgConfig:
    """The grid impedance identified on line (the adaptive PLLs): in windows after the entry into
    RUN, until one fits; the identified rg and Lg then correct the observer's estimate, which
    uses plant.rg_ohm and plant.lg_h (the configured, starting values)."""
    estimate: bool = _f(False, "", "identify rg and Lg in RUN and correct the observer's estimate with them")
    window_s: float = _f(0.3, "s", "one identification window (the first starts at the entry into RUN, with the "
                         "current's ramp: its excitation)", ge=0.05, le=2.0)  # bounds: 2 s keeps the sums of the integer step within int64 with margin; below 50 ms the band-pass has not answered a step
    band_hz: float = _f(10.0, "Hz", "corner of the band-pass through which the regression sees v and ig (it removes "
                        "the grid voltage's constant in the frame)", ge=1.0, le=100.0)  # bounds: within the window's span and well below the grid frequency
    min_step_a: float = _f(0.1, "A", "the least excitation that identifies: a window whose current changes less "
                           "than a step of this size is 'unexcited' (the configured values stay)", gt=0.0, le=100.0)
    max_misfit: float = _f(0.01, "", "a window whose residual exceeds this fraction of the band-passed voltage's "
                           "energy is a 'misfit' (a disturbance of the grid in the window)", gt=0.0, lt=1.0)
    max_ratio: float = _f(3.0, "", "an identified rg or Lg beyond this factor of the configured one is "
                          "'out_of_range'", gt=1.0, le=10.0)


@dataclass(frozen=True)
class CurrentConfig:
    """dq PI of the converter current, with voltage feed-forward and decoupling.

    The paper's Kp = 1250, Ki = 50000 are continuous-time values, unstable when
    sampled at 30 kHz with one period of delay (see ``pll_codegen.stability``);
    the default is a bandwidth of about fs/20.
    """
    kp_v_per_a: float = _f(89.5, "V/A", "proportional gain", gt=0.0, le=1e4)  # bounds: the stable-range search goes to 1e4 V/A
    ki_v_per_as: float = _f(3580.0, "V/(A s)", "integral gain", ge=0.0, le=1e8)  # bounds: numerics; the loop check refuses unstable gains


@dataclass(frozen=True)
class StartupConfig:
    """Start-up state machine: INIT (offset calibration) -> SYNC (outputs off) -> RUN (ramp)."""
    init_s: float = _f(0.02, "s", "time in INIT; with calibration, rounded to whole nominal grid periods",
                       ge=0.0, le=1.0)
    calibrate: bool = _f(True, "", "in INIT (outputs off, so no converter current), measure the converter-"
                         "current channels' zero codes and subtract them afterwards")
    lock_tol_deg: float = _f(1.0, "deg", "SYNC: the phase-error estimate's mean over lock_hold_s that counts as "
                             "locked (a mean over one grid period: unbalance and harmonics ripple around it)",
                             gt=0.0, le=180.0)  # bounds: a phase error cannot exceed 180 deg
    lock_peak_deg: float = _f(10.0, "deg", "... with the estimate within this all the while (a PLL slipping "
                              "cycles has a mean near zero too)", gt=0.0, le=180.0)
    lock_hold_s: float = _f(0.02, "s", "time the lock must hold before RUN", ge=0.0, le=10.0)  # bounds: 10 s, a sample counter of int32 at any f_pwm
    ramp_s: float = _f(0.05, "s", "current reference ramp after enable", ge=0.0, le=10.0)  # bounds: as lock_hold_s
    lost_lock_deg: float = _f(45.0, "deg", "RUN: a phase-error estimate beyond this (or an estimate out of its bounds) ...", gt=0.0, le=180.0)
    lost_lock_s: float = _f(0.04, "s", "... for this long is a loss of lock (FAULT); in SYNC, estimates out of "
                            "their bounds for this long restart the synchronisation", gt=0.0, le=10.0)  # bounds: as lock_hold_s (1e9 s would never trip)
    sync_timeout_s: float = _f(0.25, "s", "SYNC that has not locked after this long restarts (observer reset)",
                               gt=0.0, le=10.0)
    sync_tries: int = _f(3, "", "synchronisation attempts before FAULT sync_failed", ge=1, le=1000)


@dataclass(frozen=True)
class EnvelopeConfig:
    """The grid's operating envelope the product guarantees (EN 50549-1 defaults for 50 Hz).

    Frequencies are fractions of the nominal ``grid.f_hz`` (47.5-51.5 Hz at 50 Hz,
    57-61.8 Hz at 60 Hz); amplitudes per unit of ``grid.vg_v``; grid strength as a
    multiple of the configured ``plant.lg_h`` and ``plant.rg_ohm``. Outside the
    envelope widened by the margins, an estimate is out of bounds: SYNC restarts,
    RUN counts it as a loss of lock.
    """
    f_min_pu: float = _f(0.95, "pu", "lowest grid frequency (EN 50549-1: 47.5 Hz at 50 Hz)", gt=0.5, le=1.0)
    f_max_pu: float = _f(1.03, "pu", "highest grid frequency (EN 50549-1: 51.5 Hz at 50 Hz)", ge=1.0, lt=1.5)
    vg_min_pu: float = _f(0.85, "pu", "lowest grid amplitude", gt=0.2, le=1.0)
    vg_max_pu: float = _f(1.10, "pu", "highest grid amplitude", ge=1.0, lt=2.0)
    rocof_hz_s: float = _f(2.0, "Hz/s", "rate of change of frequency withstood (+-)", ge=0.0, le=20.0)
    strength_min: float = _f(0.5, "x", "smallest Lg, rg the observer is told, times the configured one",
                             gt=0.0, le=1.0)
    strength_max: float = _f(1.5, "x", "largest Lg, rg the observer is told, times the configured one",
                             ge=1.0, le=10.0)
    p_min_w: float = _f(0.0, "W", "lowest active power", ge=0.0)
    f_margin_pu: float = _f(0.02, "pu", "frequency estimates beyond the envelope by this are out of bounds",
                            gt=0.0, le=0.2)
    vg_hat_min_pu: float = _f(0.4, "pu", "amplitude estimates below this are out of bounds (a 50 % sag rides "
                              "through; under-voltage is protection's)", gt=0.0, le=1.0)
    vg_hat_max_pu: float = _f(1.5, "pu", "amplitude estimates above this are out of bounds", ge=1.0, le=5.0)

    def f_bounds_hz(self, f_nom: float) -> tuple[float, float]:
        """The band outside which a frequency estimate is out of bounds [Hz]."""
        return ((self.f_min_pu - self.f_margin_pu) * f_nom, (self.f_max_pu + self.f_margin_pu) * f_nom)


@dataclass(frozen=True)
class ProtectionConfig:
    """Trip limits. A trip latches until an explicit reset."""
    i_trip_a: float = _f(4.0, "A", "software overcurrent limit, any phase current (instantaneous)", gt=0.0, le=1e4)  # bounds: numerics; the current channel's range is checked
    i_hw_trip_a: float = _f(5.0, "A", "hardware (TLC372 -> BKIN) overcurrent threshold", gt=0.0, le=1e4)  # bounds: as i_trip_a (sensors.hardware_trip)
    v_max_v: float = _f(480.0, "V", "PCC over-voltage limit (amplitude)", gt=0.0, le=1e5)  # bounds: as grid.vg_v; the voltage channel's range is checked
    v_min_v: float = _f(100.0, "V", "PCC under-voltage limit (amplitude) in RUN ...", ge=0.0)
    v_min_s: float = _f(0.01, "s", "... when it lasts this long (rides through the LC ringing of a sag)", ge=0.0, le=10.0)  # bounds: as startup.lock_hold_s
    v_short_v: float = _f(40.0, "V", "PCC collapse (short circuit) in RUN: trips in the same sample", ge=0.0)
    ig_trip_a: float = _f(4.0, "A", "grid-current overcurrent limit: |ig| (the dq magnitude), checked once per 16 samples", gt=0.0, le=1e4)  # bounds: as i_trip_a
    vdc_max_v: float = _f(850.0, "V", "DC-link over-voltage trip (any state)", gt=0.0, le=4000.0)  # bounds: the 1700 V device class with margin; the Vdc channel's range is checked
    vdc_min_v: float = _f(560.0, "V", "DC-link under-voltage trip in SYNC, RUN and STOP", ge=0.0, le=4000.0)  # bounds: as vdc_max_v
    offset_window_lsb: float = _f(100.0, "LSB", "calibrated current zero codes further than this from the nominal one: "
                                  "FAULT sensor_offset", gt=0.0, le=2048.0)  # bounds: half the 12-bit range
    i_sum_a: float = _f(0.4, "A", "|ia + ib + ic| beyond this ...", gt=0.0, le=1e4)  # bounds: as i_trip_a
    i_sum_s: float = _f(0.002, "s", "... for this long: FAULT current_sum (a stuck or saturated current sensor)", ge=0.0, le=10.0)  # bounds: as v_min_s
    preset: str = _f("custom", "", "grid-code interface protection: 'en50549-1', 'ieee1547-cat2' (they set the "
                     "ov/uv/of/uf stages and the ROCOF limit) or 'custom' (the fields below)",
                     choices=("custom", "en50549-1", "ieee1547-cat2"))
    ov1_pu: float = _f(1.12, "pu", "over-voltage stage 1 (|v_pcc| / grid.vg_v) ...", gt=1.0, le=2.0)
    ov1_s: float = _f(2.5, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: 10 min, the longest grid-code stage
    ov2_pu: float = _f(1.18, "pu", "over-voltage stage 2 ...", gt=1.0, le=2.0)
    ov2_s: float = _f(0.12, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    uv1_pu: float = _f(0.8, "pu", "under-voltage stage 1 ...", ge=0.0, lt=1.0)
    uv1_s: float = _f(2.5, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    uv2_pu: float = _f(0.5, "pu", "under-voltage stage 2 ...", ge=0.0, lt=1.0)
    uv2_s: float = _f(0.12, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    of1_hz: float = _f(2.25, "Hz", "over-frequency stage 1, above grid.f_hz by ... (the custom stages clear the paper's 52 Hz step)", gt=0.0, le=50.0)
    of1_s: float = _f(2.5, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    of2_hz: float = _f(2.4, "Hz", "over-frequency stage 2 ...", gt=0.0, le=50.0)
    of2_s: float = _f(0.12, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    uf1_hz: float = _f(3.1, "Hz", "under-frequency stage 1, below grid.f_hz by ...", gt=0.0, le=50.0)
    uf1_s: float = _f(2.5, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    uf2_hz: float = _f(3.3, "Hz", "under-frequency stage 2 ...", gt=0.0, le=50.0)
    uf2_s: float = _f(0.12, "s", "... clearing time", ge=0.0, le=600.0)  # bounds: as ov1_s
    rocof_hz_s: float = _f(5.0, "Hz/s", "|df/dt| of the frequency estimate beyond this ...", gt=0.0, le=100.0)
    rocof_s: float = _f(0.3, "s", "... for this long: FAULT rocof", ge=0.0, le=600.0)  # bounds: as ov1_s
    rocof_window_s: float = _f(0.1, "s", "window over which df/dt is measured", gt=0.0, le=2.0)
    v_meas_s: float = _f(0.005, "s", "detection time of the voltage amplitude, taken off the voltage stages' "
                         "clearing times", ge=0.0, le=1.0)
    f_meas_s: float = _f(0.02, "s", "detection time of the frequency estimate, taken off the frequency stages' "
                         "clearing times", ge=0.0, le=1.0)


@dataclass(frozen=True)
class VoltageSensorConfig:
    """Divider -> AMC1301 -> difference amplifier -> ADC (same chain on every phase)."""
    r_top_ohm: float = _f(2.0e6, "ohm", "divider top resistor (linear to 523 V with the defaults)", gt=0.0, ge=1.0, le=1e10)  # bounds: resistors from 1 ohm to 10 Gohm
    r_bottom_ohm: float = _f(1.0e3, "ohm", "divider bottom resistor (across the AMC1301 input)", gt=0.0, ge=1.0, le=1e10)  # bounds: as r_top_ohm
    amc_input_ohm: float = _f(22e3, "ohm", "AMC1301 differential input impedance", gt=0.0, ge=1.0, le=1e16)  # bounds: 1e15 and up: an ideal (unloading) input
    amc_gain: float = _f(8.2, "V/V", "AMC1301 gain", gt=0.0, le=1000.0)  # bounds: isolation amplifiers have gains of 1..100
    amc_linear_v: float = _f(0.250, "V", "AMC1301 linear input range (+-)", gt=0.0, le=100.0)  # bounds: an input range of volts, not kV
    amc_clip_v: float = _f(0.302, "V", "AMC1301 input where the output clips (+-)", gt=0.0, le=100.0)  # bounds: as amc_linear_v
    diffamp_gain: float = _f(0.667, "V/V", "difference amplifier gain", gt=0.0, le=1000.0)  # bounds: as amc_gain
    offset_v: float = _f(1.65, "V", "difference amplifier output offset", gt=0.0, le=3.6)  # bounds: inside the ADC's 3.6 V maximum reference


@dataclass(frozen=True)
class VdcSensorConfig:
    """DC-link voltage: divider -> AMC1301 -> difference amplifier -> ADC, like the PCC
    voltage, with the output offset near the bottom rail (the voltage is positive)."""
    r_top_ohm: float = _f(4.0e6, "ohm", "divider top resistor (linear to 1045 V with the defaults)", gt=0.0, ge=1.0, le=1e10)  # bounds: as voltage_sensor.r_top_ohm
    r_bottom_ohm: float = _f(1.0e3, "ohm", "divider bottom resistor (across the AMC1301 input)", gt=0.0, ge=1.0, le=1e10)  # bounds: as r_top_ohm
    amc_input_ohm: float = _f(22e3, "ohm", "AMC1301 differential input impedance", gt=0.0, ge=1.0, le=1e16)  # bounds: as voltage_sensor.amc_input_ohm
    amc_gain: float = _f(8.2, "V/V", "AMC1301 gain", gt=0.0, le=1000.0)  # bounds: as voltage_sensor.amc_gain
    amc_linear_v: float = _f(0.250, "V", "AMC1301 linear input range (+-)", gt=0.0, le=100.0)  # bounds: as voltage_sensor.amc_linear_v
    amc_clip_v: float = _f(0.302, "V", "AMC1301 input where the output clips (+-)", gt=0.0, le=100.0)  # bounds: as amc_linear_v
    diffamp_gain: float = _f(1.3, "V/V", "difference amplifier gain", gt=0.0, le=1000.0)  # bounds: as amc_gain
    offset_v: float = _f(0.3, "V", "difference amplifier output offset (0 V DC link)", gt=0.0, le=3.6)  # bounds: as voltage_sensor.offset_v


@dataclass(frozen=True)
class CurrentSensorConfig:
    """LEM LA 100-P -> burden -> level shift -> ADC (same chain on every phase)."""
    ratio: float = _f(2000.0, "", "conversion ratio (1:2000)", gt=0.0, ge=1.0, le=1e5)  # bounds: transducer turns ratios 1:1..1:100000
    primary_turns: int = _f(10, "", "primary turns through the sensor", ge=1, le=150)  # bounds: the LA 100-P measures 150 A-turns: more turns leave < 1 A
    burden_ohm: float = _f(47.0, "ohm", "measuring (burden) resistor", gt=0.0, le=1e5)  # bounds: the LA 100-P drives at most a few hundred ohm
    gain: float = _f(1.0, "V/V", "level-shifter gain", gt=0.0, le=1000.0)  # bounds: as voltage_sensor.amc_gain
    offset_v: float = _f(1.65, "V", "level-shifter output offset", gt=0.0, le=3.6)  # bounds: as voltage_sensor.offset_v


@dataclass(frozen=True)
class AdcConfig:
    """ADC and channel map (triple simultaneous: phase a on ADC1, b on ADC2, c on ADC3)."""
    vref_v: float = _f(3.3, "V", "ADC reference voltage", gt=0.0, ge=1.8, le=3.6)  # bounds: VREF+ of the F407, 1.8 V..VDDA (DS8626 table 66)
    bits: int = _f(12, "bit", "ADC resolution", choices=(12,))  # the F407 converts 12 bits; adc.c sets RES = 12 bit
    sample_cycles: int = _f(15, "ADC cycles", "sample time", choices=(3, 15, 28, 56, 84, 112, 144, 480))
    ch_ia: int = _f(8, "", "ADC1 channel of converter current a (IN8 = PB0)", ge=0, le=15)
    ch_ib: int = _f(9, "", "ADC2 channel of converter current b (IN9 = PB1)", ge=0, le=15)
    ch_ic: int = _f(1, "", "ADC3 channel of converter current c (IN1 = PA1)", ge=0, le=15)
    ch_iga: int = _f(14, "", "ADC1 channel of grid current a (IN14 = PC4)", ge=0, le=15)
    ch_igb: int = _f(15, "", "ADC2 channel of grid current b (IN15 = PC5)", ge=0, le=15)
    ch_igc: int = _f(2, "", "ADC3 channel of grid current c (IN2 = PA2)", ge=0, le=15)
    ch_va: int = _f(11, "", "ADC1 channel of PCC voltage a (IN11 = PC1)", ge=0, le=15)
    ch_vb: int = _f(12, "", "ADC2 channel of PCC voltage b (IN12 = PC2)", ge=0, le=15)
    ch_vc: int = _f(3, "", "ADC3 channel of PCC voltage c (IN3 = PA3)", ge=0, le=15)
    ch_vdc: int = _f(10, "", "ADC1 channel of the DC-link voltage (IN10 = PC0; injected rank 4)", ge=0, le=15)


@dataclass(frozen=True)
class BoardConfig:
    """STM32F407 board: clock, timer, pins, watchdog."""
    hse_hz: float = _f(8e6, "Hz", "external crystal frequency", ge=4e6, le=26e6)
    sysclk_hz: float = _f(168e6, "Hz", "system clock (TIM1 runs at this rate)", gt=0.0, ge=12.5e6, le=168e6)  # bounds: VCO >= 100 MHz / PLLP 8 (RM0090)
    dead_time_ns: float = _f(1500.0, "ns", "dead time of each complementary pair", ge=0.0, le=1e6)  # bounds: numerics; board.dead_time encodes up to 6 us
    bkin_active_high: bool = _f(False, "", "BKIN polarity (TLC372 open drain pulls low on a fault)")
    iwdg_timeout_ms: float = _f(10.0, "ms", "independent watchdog timeout", gt=0.0, le=32768.0)  # bounds: the IWDG's longest, 4095 x 256 / 32 kHz
    pwm_pins: str = _f("PE9,PE11,PE13,PE8,PE10,PE12", "", "TIM1 CH1,CH2,CH3,CH1N,CH2N,CH3N pins (AF1)")
    bkin_pin: str = _f("PE15", "", "TIM1 BKIN pin (AF1)")
    enable_pin: str = _f("PD0", "", "operator enable input (with the operator link's enable, either enables)")
    enable_active_high: bool = _f(True, "", "enable input polarity (True: high enables; the pull is the other way)")
    link_usart: str = _f("USART1", "", "the operator link's USART",
                            choices=("USART1", "USART2", "USART3", "USART6"))
    link_tx_pin: str = _f("PB6", "", "the link's TX pin (the USART's AF7/AF8 pin; to the adapter's RX)")
    link_rx_pin: str = _f("PB7", "", "the link's RX pin (to the adapter's TX; internal pull-up: an open wire idles)")
    link_baud: int = _f(921600, "baud", "the link's rate (8 data bits, no parity, 1 stop bit)",
                        ge=9600, le=2_625_000)  # bounds: 9600 the slowest common rate; 84 MHz / 32 the fastest on APB2 at 16x oversampling


@dataclass(frozen=True)
class BudgetConfig:
    """What the firmware may cost on the target: ``pll-codegen bench`` and the report judge
    the measured figures against these (docs/design.md, "Budgets").

    The ISR figures are executed instructions per control interrupt (``ADC_IRQHandler``
    and everything it calls) in the processor-in-the-loop run, the worst case over the
    bench's runs (``paper_vg_step``, the run in which the voltage limit acts, the run
    through the calibration's end, a trip and an acknowledge). The observer task (PendSV,
    every ``ls.decimation`` periods) is not part of the ISR; the CPU load counts it: N
    control ISRs and one task per N periods must fit in N periods (its deadline).
    The defaults are the project's budget: at most 1300 instructions, 800 the aim; the
    CPU load, flash and RAM default to what the STM32F407VG has.
    """
    isr_instructions_max: int = _f(1300, "instructions", "worst-case executed instructions per control ISR "
                                   "(PIL, both bench runs)", ge=1, le=168_000)  # bounds: the cycles of one period at the slowest control rate (168 MHz / 1 kHz), at least one per instruction
    isr_instructions_bound_max: int = _f(1000, "instructions", "the static bound of the control ISR (the "
                                         "longest path of its control-flow graph, every path counted)",
                                         ge=1, le=168_000)  # bounds: as isr_instructions_max
    isr_instructions_aim: int = _f(800, "instructions", "the aim for the worst-case ISR (reported, not a limit)",
                                   ge=1, le=168_000)  # bounds: as isr_instructions_max, and <= it (cross check)
    cpu_load_max_pct: float = _f(100.0, "%", "worst-case estimated cycles of N control ISRs and one observer "
                                 "task over N control periods (N = ls.decimation; the flash as it is: 5 wait "
                                 "states, the ART's caches and prefetch)", gt=0.0,
                                 le=100.0)  # bounds: an ISR longer than its period overruns
    flash_bytes_max: int = _f(1048576, "B", "flash image (vector table, code, rodata, .data image)",
                              ge=1, le=1048576)  # bounds: the STM32F407VG's 1 MiB flash
    ram_bytes_max: int = _f(131072, "B", "SRAM: .data + .bss + the linker's stack reserve",
                            ge=1, le=131072)  # bounds: the STM32F407VG's 128 KiB SRAM (SRAM1 + SRAM2)


_SECTIONS: dict[str, type] = {
    "plant": PlantConfig,
    "grid": GridConfig,
    "converter": ConverterConfig,
    "reference": ReferenceConfig,
    "pll": PllConfig,
    "ls": LsConfig,
    "zg": ZgConfig,
    "current": CurrentConfig,
    "startup": StartupConfig,
    "envelope": EnvelopeConfig,
    "protection": ProtectionConfig,
    "voltage_sensor": VoltageSensorConfig,
    "vdc_sensor": VdcSensorConfig,
    "current_sensor": CurrentSensorConfig,
    "adc": AdcConfig,
    "board": BoardConfig,
    "budget": BudgetConfig,
}


@dataclass(frozen=True)
class Config:
    """The whole converter description; one attribute per TOML table."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    converter: ConverterConfig = field(default_factory=ConverterConfig)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    pll: PllConfig = field(default_factory=PllConfig)
    ls: LsConfig = field(default_factory=LsConfig)
    zg: ZgConfig = field(default_factory=ZgConfig)
    current: CurrentConfig = field(default_factory=CurrentConfig)
    startup: StartupConfig = field(default_factory=StartupConfig)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    protection: ProtectionConfig = field(default_factory=ProtectionConfig)
    voltage_sensor: VoltageSensorConfig = field(default_factory=VoltageSensorConfig)
    vdc_sensor: VdcSensorConfig = field(default_factory=VdcSensorConfig)
    current_sensor: CurrentSensorConfig = field(default_factory=CurrentSensorConfig)
    adc: AdcConfig = field(default_factory=AdcConfig)
    board: BoardConfig = field(default_factory=BoardConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    source: str = "<default>"

    @property
    def ts_s(self) -> float:
        """Control period [s]."""
        return 1.0 / self.converter.f_pwm_hz

    @property
    def ts_obs_s(self) -> float:
        """The observer's period [s]: ``ls.decimation`` control periods (the adaptive PLLs)."""
        return self.ls.decimation / self.converter.f_pwm_hz

    @property
    def omega_nom(self) -> float:
        """Nominal grid angular frequency [rad/s]."""
        return 2.0 * math.pi * self.grid.f_hz

    @property
    def pll_gains(self) -> tuple[float, float]:
        """The PLL's (Kp [rad/s per rad], Ki [rad/s^2 per rad]): ``pll.kp, pll.ki``, or with
        ``pll.bandwidth_hz`` the PI whose closed loop (s Kp + Ki) / (s^2 + s Kp + Ki) has that -3 dB
        bandwidth at the damping ``pll.damping``: wn = 2 pi B / sqrt(1 + 2 z^2 + sqrt((1 + 2 z^2)^2 + 1)),
        Kp = 2 z wn, Ki = wn^2."""
        pl = self.pll
        if pl.bandwidth_hz <= 0.0:
            return pl.kp, pl.ki
        return pi_from_bandwidth(pl.bandwidth_hz, pl.damping)

    @property
    def v_ref_peak_v(self) -> float:
        """PCC voltage reference as a phase peak [V]."""
        return self.reference.v_ref_v_ll_rms * math.sqrt(2.0 / 3.0)


#: the grid codes' interface protection: over-/under-voltage stages [pu of grid.vg_v], over-/
#: under-frequency stages [Hz from the base frequency], their clearing times [s] and the
#: ROCOF limit. Typical default settings of the standards (EN 50549-1:2019 on a 50 Hz base;
#: IEEE 1547-2018 category II on a 60 Hz base, which asks for no ROCOF trip: the limit sits
#: above its 2 Hz/s ride-through); a network operator's own settings rule: use "custom".
PRESETS: dict[str, dict[str, float]] = {
    "en50549-1": {"ov1_pu": 1.10, "ov1_s": 3.0, "ov2_pu": 1.15, "ov2_s": 0.2, "uv1_pu": 0.85, "uv1_s": 1.5,
                  "uv2_pu": 0.45, "uv2_s": 0.2, "of1_hz": 1.5, "of1_s": 0.1, "of2_hz": 2.0, "of2_s": 0.1,
                  "uf1_hz": 2.5, "uf1_s": 0.1, "uf2_hz": 3.0, "uf2_s": 0.1, "rocof_hz_s": 2.0, "rocof_s": 0.5},
    "ieee1547-cat2": {"ov1_pu": 1.10, "ov1_s": 2.0, "ov2_pu": 1.20, "ov2_s": 0.16, "uv1_pu": 0.70, "uv1_s": 10.0,
                      "uv2_pu": 0.45, "uv2_s": 0.16, "of1_hz": 1.2, "of1_s": 300.0, "of2_hz": 2.0, "of2_s": 0.16,
                      "uf1_hz": 1.5, "uf1_s": 300.0, "uf2_hz": 3.5, "uf2_s": 0.16, "rocof_hz_s": 3.0,
                      "rocof_s": 0.5},
}
#: the base frequency of each preset's frequency stages [Hz] (they scale with grid.f_hz)
PRESET_F_BASE = {"en50549-1": 50.0, "ieee1547-cat2": 60.0}
GRID_CODE_FIELDS = tuple(PRESETS["en50549-1"])


def with_preset(cfg: "Config", preset: str) -> "Config":
    """``cfg`` with ``protection.preset`` set (a named preset's stage fields back to their
    defaults, which it replaces; ``custom`` keeps them)."""
    over: dict = {"preset": preset}
    if preset != "custom":
        dflt = ProtectionConfig()
        over.update({k: getattr(dflt, k) for k in GRID_CODE_FIELDS})
    return with_overrides(cfg, protection=over)


def grid_code_values(cfg: "Config") -> dict[str, float]:
    """The effective interface-protection stages: the preset's (frequency offsets scaled to
    grid.f_hz), or the ``protection`` fields with ``preset = "custom"``."""
    pr = cfg.protection
    if pr.preset == "custom":
        return {k: getattr(pr, k) for k in GRID_CODE_FIELDS}
    scale = cfg.grid.f_hz / PRESET_F_BASE[pr.preset]
    return {k: v * scale if k.endswith("_hz") else v for k, v in PRESETS[pr.preset].items()}


def default_config_text() -> str:
    """The embedded default configuration (the paper's converter) as TOML text."""
    return resources.files("pll_codegen").joinpath("data/default.toml").read_text(encoding="utf-8")


def _merge(base: dict, over: Mapping, prefix: str = "") -> dict:
    out = copy.deepcopy(base)
    for key, val in over.items():
        name = f"{prefix}{key}"
        if key not in out:
            near = difflib.get_close_matches(str(key), [str(k) for k in out], n=1, cutoff=0.6)
            raise ConfigError(name, val, f"unknown field (did you mean {prefix}{near[0]}?)" if near else
                              "unknown field (expected one of " + ", ".join(out) + ")")
        if isinstance(out[key], dict):
            if not isinstance(val, Mapping):
                raise ConfigError(name, val, "must be a table")
            out[key] = _merge(out[key], val, name + ".")
        else:
            out[key] = val
    return out


def _section_dict(cls) -> dict:
    return {f.name: f.default for f in fields(cls)}


def config_from_dict(data: Mapping, source: str = "<dict>") -> Config:
    """Build a validated :class:`Config` from a mapping of TOML tables.

    Missing fields take their default; unknown ones are refused.
    """
    base = {name: _section_dict(cls) for name, cls in _SECTIONS.items()}
    merged = _merge(base, data)
    sections = {}
    for sec_name, cls in _SECTIONS.items():
        values = {}
        for f in fields(cls):
            values[f.name] = _check_field(f"{sec_name}.{f.name}", merged[sec_name][f.name], f)
        sections[sec_name] = cls(**values)
    cfg = Config(**sections, source=source)
    _check_cross(cfg)
    return cfg


def _check_cross(cfg: Config) -> None:
    """Checks that involve more than one field."""
    if cfg.protection.i_hw_trip_a < cfg.protection.i_trip_a:
        raise ConfigError("protection.i_hw_trip_a", cfg.protection.i_hw_trip_a,
                          f"must be >= protection.i_trip_a = {cfg.protection.i_trip_a} [A] "
                          "(the hardware trip backs up the software one)")
    if cfg.startup.calibrate and round(cfg.startup.init_s * cfg.grid.f_hz) < 1:
        raise ConfigError("startup.init_s", cfg.startup.init_s,
                          f"calibration needs at least one grid period ({1.0 / cfg.grid.f_hz:g} s)")
    if cfg.protection.v_short_v > cfg.protection.v_min_v:
        raise ConfigError("protection.v_short_v", cfg.protection.v_short_v,
                          f"must be <= protection.v_min_v = {cfg.protection.v_min_v} [V]")
    if cfg.protection.v_min_v >= cfg.protection.v_max_v:
        raise ConfigError("protection.v_min_v", cfg.protection.v_min_v,
                          f"must be < protection.v_max_v = {cfg.protection.v_max_v} [V]")
    for sec in ("voltage_sensor", "vdc_sensor"):
        vs = getattr(cfg, sec)
        if vs.amc_clip_v < vs.amc_linear_v:
            raise ConfigError(f"{sec}.amc_clip_v", vs.amc_clip_v, f"must be >= {sec}.amc_linear_v")
    reach = cfg.converter.vdc_v / (math.sqrt(3.0) if cfg.converter.modulation == "minmax" else 2.0)
    if cfg.v_ref_peak_v >= reach:
        raise ConfigError("reference.v_ref_v_ll_rms", cfg.reference.v_ref_v_ll_rms,
                          f"PCC peak {cfg.v_ref_peak_v:.1f} V is beyond the modulator's reach "
                          f"{reach:.1f} V at converter.vdc_v = {cfg.converter.vdc_v} V")
    pr = cfg.protection
    if pr.vdc_min_v >= cfg.converter.vdc_v or cfg.converter.vdc_v >= pr.vdc_max_v:
        raise ConfigError("protection.vdc_min_v", pr.vdc_min_v,
                          f"need protection.vdc_min_v < converter.vdc_v = {cfg.converter.vdc_v} < "
                          f"protection.vdc_max_v = {pr.vdc_max_v} [V]")
    if cfg.converter.vdc_floor_v > pr.vdc_min_v:
        raise ConfigError("converter.vdc_floor_v", cfg.converter.vdc_floor_v,
                          f"must be <= protection.vdc_min_v = {pr.vdc_min_v} [V] (the floor acts below the trip)")
    if cfg.converter.vdc_floor_v <= 0.5 * cfg.converter.vdc_v:
        raise ConfigError("converter.vdc_floor_v", cfg.converter.vdc_floor_v,
                          f"must be above half of converter.vdc_v = {cfg.converter.vdc_v} [V]: the feed-forward "
                          "VDC_NOM / Vdc is held below 2 (Q30)")
    if pr.preset != "custom":
        dflt = ProtectionConfig()
        for k in GRID_CODE_FIELDS:
            if getattr(pr, k) != getattr(dflt, k):
                raise ConfigError(f"protection.{k}", getattr(pr, k),
                                  f"is set, but protection.preset = {pr.preset!r} sets the stages: use "
                                  "preset = \"custom\" to set them one by one")
    n_ramp = round(cfg.startup.ramp_s * cfg.converter.f_pwm_hz)
    if n_ramp < 2:
        raise ConfigError("startup.ramp_s", cfg.startup.ramp_s,
                          f"is {n_ramp} control period(s): at least 2 (a ramp step of 2^31 is not a ramp)")
    gc = grid_code_values(cfg)
    f_lo, f_hi = cfg.envelope.f_bounds_hz(cfg.grid.f_hz)
    for st, sign in (("of1", 1), ("of2", 1), ("uf1", -1), ("uf2", -1)):
        f_st = cfg.grid.f_hz + sign * gc[st + "_hz"]
        if not f_lo < f_st < f_hi:
            field = f"protection.{st}_hz" if pr.preset == "custom" else "protection.preset"
            raise ConfigError(field, gc[st + "_hz"] if pr.preset == "custom" else pr.preset,
                              f"stage {st} at {f_st:.3f} Hz lies outside the frequency estimate's bounds "
                              f"({f_lo:.3f}, {f_hi:.3f}) Hz (envelope.f_min_pu/f_max_pu/f_margin_pu): "
                              "the loss of lock would trip first")
    for a, b in (("ov1_pu", "ov2_pu"), ("uv2_pu", "uv1_pu"), ("of1_hz", "of2_hz"), ("uf1_hz", "uf2_hz")):
        if pr.preset == "custom" and getattr(pr, a) > getattr(pr, b):
            raise ConfigError(f"protection.{a}", getattr(pr, a), f"must be <= protection.{b} = {getattr(pr, b)}")
    env = cfg.envelope
    if env.p_min_w > cfg.reference.p_ref_w:
        raise ConfigError("envelope.p_min_w", env.p_min_w,
                          f"must be <= reference.p_ref_w = {cfg.reference.p_ref_w} [W] (the rated power)")
    if env.vg_hat_min_pu >= env.vg_min_pu:
        raise ConfigError("envelope.vg_hat_min_pu", env.vg_hat_min_pu,
                          f"must be < envelope.vg_min_pu = {env.vg_min_pu} (an estimate inside the envelope "
                          "must be in bounds)")
    if env.vg_hat_max_pu <= env.vg_max_pu:
        raise ConfigError("envelope.vg_hat_max_pu", env.vg_hat_max_pu,
                          f"must be > envelope.vg_max_pu = {env.vg_max_pu}")
    if cfg.startup.lost_lock_s < 0.02:
        # measured: after each SYNC start the estimates are out of bounds for 7.6-11.7 ms over
        # the envelope's corners, so a shorter qualification would abort every try
        raise ConfigError("startup.lost_lock_s", cfg.startup.lost_lock_s,
                          "must be >= 0.02 [s]: in SYNC it qualifies estimates out of bounds, which they are "
                          "for up to 12 ms after every start of the observer")
    if cfg.startup.lock_tol_deg >= cfg.startup.lock_peak_deg:
        raise ConfigError("startup.lock_tol_deg", cfg.startup.lock_tol_deg,
                          f"must be < startup.lock_peak_deg = {cfg.startup.lock_peak_deg} [deg] (a mean within the "
                          "peak)")
    if cfg.startup.sync_timeout_s <= cfg.startup.lock_hold_s:
        raise ConfigError("startup.sync_timeout_s", cfg.startup.sync_timeout_s,
                          f"must be > startup.lock_hold_s = {cfg.startup.lock_hold_s} [s] (a lock must fit)")
    if cfg.ls.beta * cfg.ts_obs_s >= math.log(2.0):   # 1 - exp(-beta Ts_obs) is a Q32 factor below 1/2
        raise ConfigError("ls.beta", cfg.ls.beta, f"must be < ln 2 x converter.f_pwm_hz / ls.decimation = "
                          f"{math.log(2.0) / cfg.ts_obs_s:.0f} [1/s] (forgetting within one observer period)")
    if cfg.budget.isr_instructions_aim > cfg.budget.isr_instructions_max:
        raise ConfigError("budget.isr_instructions_aim", cfg.budget.isr_instructions_aim,
                          f"must be <= budget.isr_instructions_max = {cfg.budget.isr_instructions_max} "
                          "[instructions] (the aim lies within the budget)")
    if cfg.ls.psc_rad_s > 0.0:
        # the filter's gain g = (1 - r) / (2 sin(w0 Ts_obs)) is a Q31 coefficient (model.psc_constants)
        t = cfg.ts_obs_s
        g = (1.0 - math.exp(-cfg.ls.psc_rad_s * t)) / (2.0 * math.sin(cfg.omega_nom * t))
        if not 0.0 < g < 0.99:
            raise ConfigError("ls.psc_rad_s", cfg.ls.psc_rad_s,
                              f"gives the positive-sequence filter a gain of {g:.3g} (it must stay below 0.99, a Q31 "
                              f"coefficient): at most about {1.9 * cfg.omega_nom:.0f} rad/s at this grid frequency")
    if cfg.zg.estimate and not cfg.pll.kind.startswith("adaptive"):
        raise ConfigError("zg.estimate", True, f"needs an adaptive pll.kind (here {cfg.pll.kind!r}): the "
                          "identified impedance corrects the observer's estimate, which the other kinds do not have")
    if cfg.pll.kind == "dsogi":
        # the SOGIs are tuned to the PLL's frequency u1, which starts at the feed-forward
        if not cfg.pll.feedforward:
            raise ConfigError("pll.feedforward", False, "pll.kind = dsogi needs it: its SOGIs are tuned to the "
                              "PLL's frequency u1, which without the feed-forward starts at 0 and stays there "
                              "(a SOGI at 0 rad/s passes nothing)")
        # k w' Ts at the clamp u1 = 2 w0 is a Q32 factor below 1/2 (integer_step.dsogi)
        if math.sqrt(2.0) * 2.0 * cfg.omega_nom * cfg.ts_s >= 0.5:
            raise ConfigError("converter.f_pwm_hz", cfg.converter.f_pwm_hz,
                              f"pll.kind = dsogi needs more than {4 * math.sqrt(2) * cfg.omega_nom:.0f} Hz "
                              "(the SOGI's gain k w' Ts at 2 w0 must stay below 1/2, a Q32 factor)")
    nyq = 0.5 / cfg.ts_obs_s
    if cfg.ls.lambda_rad_s / (2 * math.pi) >= nyq / 2:
        raise ConfigError("ls.lambda_rad_s", cfg.ls.lambda_rad_s,
                          f"filter pole must be well below the observer's Nyquist rate {nyq:.0f} Hz "
                          f"(converter.f_pwm_hz / ls.decimation / 2)")


def load_config(path: str | Path | None = None) -> Config:
    """Load the default configuration, with the TOML file ``path`` merged onto it.

    Raises
    ------
    ConfigError
        On an unreadable file, a TOML syntax error or an invalid field.
    """
    default = tomllib.loads(default_config_text())
    if path is None:
        return config_from_dict(default, "<default>")
    user = read_toml(path, "--config")
    base = {name: _section_dict(cls) for name, cls in _SECTIONS.items()}
    return config_from_dict(_merge(_merge(base, default), user), str(path))


def read_toml(path: str | Path, flag: str) -> dict:
    """The TOML file ``path`` as a dict; every failure is a :class:`ConfigError` naming ``flag``:
    unreadable, not UTF-8 (a UTF-8 byte-order mark is accepted), nested too deeply, bad syntax."""
    limit = 1 << 20                                 # 1 MiB: /dev/zero or a log is not a configuration
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)
        if len(raw) > limit:
            raise ConfigError(flag, str(path), "larger than 1 MiB: not a configuration or scenario file")
    except OSError as exc:
        raise ConfigError(flag, str(path), f"cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:                       # e.g. an embedded NUL in the path
        raise ConfigError(flag, str(path), f"cannot read: {exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(flag, str(path), f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                          f"{exc.start}); save the file as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(flag, str(path), f"TOML syntax error: {exc}") from None
    except RecursionError:
        raise ConfigError(flag, str(path), "TOML nested too deeply") from None


def with_overrides(cfg: Config, **sections: Mapping[str, Any]) -> Config:
    """A copy of ``cfg`` with some fields replaced, validated again.

    >>> cfg = with_overrides(load_config(), pll={"kind": "conventional_atan"})
    >>> cfg.pll.kind
    'conventional_atan'
    """
    data = {name: dataclasses.asdict(getattr(cfg, name)) for name in _SECTIONS}
    data = _merge(data, sections)
    return config_from_dict(data, cfg.source)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


def config_to_toml(cfg: Config) -> str:
    """The effective configuration as TOML, each field commented with unit and meaning."""
    src = "".join(c if c.isprintable() else "?" for c in cfg.source)   # a file name cannot add lines
    lines = [f"# effective configuration (source: {src})"]
    for name, cls in _SECTIONS.items():
        sec = getattr(cfg, name)
        lines.append("")
        lines.append(f"[{name}]")
        for f in fields(cls):
            unit = f" [{f.metadata['unit']}]" if f.metadata["unit"] else ""
            lines.append(f"{f.name} = {_toml_value(getattr(sec, f.name))}  # {f.metadata['doc']}{unit}")
    return "\n".join(lines) + "\n"
