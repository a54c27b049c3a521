"""Measurement chains from the converter's terminals to the ADC codes.

Two chains, the same on every phase (see ``docs/hardware.md``, "Measurement chains"):

* voltage: resistive divider (``r_top`` over ``r_bottom`` in parallel with the
  AMC1301 input impedance) -> AMC1301 (gain, clipping at +-``amc_clip_v`` at
  its input) -> difference amplifier (gain, output offset) -> ADC;
* current: LEM LA 100-P (``primary_turns`` through it, ratio 1:``ratio``) ->
  burden resistor -> level shifter (gain, output offset) -> ADC.

Both are affine up to their clipping points, so each is described by a
:class:`LinearChain`: ADC-pin volts per physical unit, the ADC-pin voltage at
zero, and the physical range before the front end saturates. The ADC
quantises with ``lsb = vref / 2**bits``, rounds to nearest (half up) and clips
to ``[0, 2**bits - 1]``. The ideal inverse is ``phys = (code - code_zero) *
phys_per_lsb``: these two numbers are what an integer scaling in C needs.

Examples
--------
>>> from pll_codegen.config import load_config
>>> cfg = load_config()
>>> v = voltage_chain(cfg)
>>> int(v.to_code(0.0))
2048
>>> round(v.phys_per_lsb, 4)
0.3081
>>> round(current_chain(cfg).phys_per_lsb * 1e3, 3)
3.428
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pll_codegen.config import Config, ConfigError

__all__ = [
    "LinearChain",
    "SensorReport",
    "HardwareTrip",
    "SoftwareTrip",
    "voltage_chain",
    "vdc_chain",
    "current_chain",
    "voltage_to_code",
    "code_to_voltage",
    "current_to_code",
    "code_to_current",
    "hardware_trip",
    "software_trip",
    "sensor_report",
    "format_sensor_report",
]


@dataclass(frozen=True)
class LinearChain:
    """An affine sensor chain into an ADC, with clipping before the ADC.

    Attributes
    ----------
    name : str
        Short label (``"v"``, ``"i"``).
    unit : str
        Physical unit of the measured quantity (``"V"`` or ``"A"``).
    gain_v_per_unit : float
        ADC-pin voltage per physical unit [V/unit].
    offset_v : float
        ADC-pin voltage at zero input [V].
    clip_lo, clip_hi : float
        Physical input where the front end saturates (AMC1301 clipping, LEM
        range) [unit].
    linear_lo, linear_hi : float
        Physical input range the front end guarantees to be linear [unit].
    front_end : str
        What limits ``linear_*`` (for reports).
    vref_v : float
        ADC reference voltage [V].
    bits : int
        ADC resolution [bit].
    """

    name: str
    unit: str
    gain_v_per_unit: float
    offset_v: float
    clip_lo: float
    clip_hi: float
    linear_lo: float
    linear_hi: float
    front_end: str
    vref_v: float
    bits: int

    @property
    def code_max(self) -> int:
        """Largest ADC code, ``2**bits - 1``."""
        return (1 << self.bits) - 1

    @property
    def lsb_v(self) -> float:
        """ADC step at the pin [V]."""
        return self.vref_v / (1 << self.bits)

    @property
    def phys_per_lsb(self) -> float:
        """Physical value of one ADC step [unit/LSB]."""
        return self.lsb_v / self.gain_v_per_unit

    @property
    def code_zero(self) -> float:
        """ADC code (not rounded) of a zero physical input [LSB]."""
        return self.offset_v / self.lsb_v

    def to_code(self, x) -> np.ndarray:
        """Physical value(s) -> ADC code(s) (vectorised).

        Parameters
        ----------
        x : array_like
            Physical input [unit].

        Returns
        -------
        numpy.ndarray of int32
            Codes in ``[0, 2**bits - 1]``: front-end clipping, then rounding to
            nearest (half up), then the ADC rails.
        """
        x = np.clip(np.asarray(x, dtype=float), self.clip_lo, self.clip_hi)
        pin = self.offset_v + self.gain_v_per_unit * x
        code = np.floor(pin / self.lsb_v + 0.5)
        return np.clip(code, 0, self.code_max).astype(np.int32)

    def to_phys(self, code) -> np.ndarray:
        """Ideal inverse: ADC code(s) -> physical value(s) [unit].

        ``(code - code_zero) * phys_per_lsb``; exact only inside the linear
        range (a clipped code does not tell how far beyond the rail it was).
        """
        return (np.asarray(code, dtype=float) - self.code_zero) * self.phys_per_lsb

    @property
    def rail_hi(self) -> float:
        """Largest input that the ADC does not clip to ``code_max`` [unit]."""
        return (self.code_max - self.code_zero) * self.phys_per_lsb

    @property
    def rail_lo(self) -> float:
        """Smallest input that the ADC does not clip to 0 [unit] (negative)."""
        return -self.code_zero * self.phys_per_lsb

    @property
    def fs_hi(self) -> float:
        """Positive linear full scale: front end and ADC rail [unit]."""
        return min(self.linear_hi, self.rail_hi)

    @property
    def fs_lo(self) -> float:
        """Negative linear full scale (a negative number) [unit]."""
        return max(self.linear_lo, self.rail_lo)

    @property
    def linear_fs(self) -> float:
        """Symmetric linear full scale ``min(fs_hi, -fs_lo)`` [unit]."""
        return min(self.fs_hi, -self.fs_lo)

    def limited_by(self) -> str:
        """Which limit sets :attr:`linear_fs`."""
        front = min(self.linear_hi, -self.linear_lo)
        if front <= min(self.rail_hi, -self.rail_lo):
            return self.front_end
        return "ADC upper rail" if self.rail_hi <= -self.rail_lo else "ADC lower rail"


def voltage_chain(cfg: Config) -> LinearChain:
    """The PCC voltage chain: divider -> AMC1301 -> difference amplifier -> ADC.

    The AMC1301 input impedance (``amc_input_ohm``) loads the divider's bottom
    resistor. Linear range: ``amc_linear_v`` at the AMC1301 input; the chain
    clips at ``amc_clip_v``.
    """
    return _amc_chain(cfg.voltage_sensor, cfg.adc, "v")


def vdc_chain(cfg: Config) -> LinearChain:
    """The DC-link voltage chain (``vdc_sensor``): the same kind of chain as the PCC
    voltage's, its output offset near the ADC's bottom rail."""
    return _amc_chain(cfg.vdc_sensor, cfg.adc, "vdc")


def _amc_chain(vs, adc, name: str) -> LinearChain:
    r_b = vs.r_bottom_ohm * vs.amc_input_ohm / (vs.r_bottom_ohm + vs.amc_input_ohm)
    k_div = r_b / (vs.r_top_ohm + r_b)
    return LinearChain(
        name=name, unit="V",
        gain_v_per_unit=k_div * vs.amc_gain * vs.diffamp_gain,
        offset_v=vs.offset_v,
        clip_lo=-vs.amc_clip_v / k_div, clip_hi=vs.amc_clip_v / k_div,
        linear_lo=-vs.amc_linear_v / k_div, linear_hi=vs.amc_linear_v / k_div,
        front_end="AMC1301 linear input range",
        vref_v=adc.vref_v, bits=adc.bits,
    )


def current_chain(cfg: Config, *, lem_range_at: float = 150.0) -> LinearChain:
    """The phase current chain: LEM LA 100-P -> burden -> level shifter -> ADC.

    Parameters
    ----------
    cfg : Config
    lem_range_at : float, optional
        Measuring range of the transducer in primary ampere-turns [A]; the LA
        100-P measures +-150 A (docs/hardware.md, "Measurement chains"). Not a config field yet.
    """
    cs, adc = cfg.current_sensor, cfg.adc
    if lem_range_at <= 0:
        raise ValueError(f"lem_range_at = {lem_range_at!r}: must be > 0 [A-turns]")
    i_max = lem_range_at / cs.primary_turns
    return LinearChain(
        name="i", unit="A",
        gain_v_per_unit=cs.primary_turns / cs.ratio * cs.burden_ohm * cs.gain,
        offset_v=cs.offset_v,
        clip_lo=-i_max, clip_hi=i_max, linear_lo=-i_max, linear_hi=i_max,
        front_end="LEM measuring range",
        vref_v=adc.vref_v, bits=adc.bits,
    )


def voltage_to_code(cfg: Config, v) -> np.ndarray:
    """Phase voltage(s) [V] -> ADC code(s) (int32 array)."""
    return voltage_chain(cfg).to_code(v)


def code_to_voltage(cfg: Config, code) -> np.ndarray:
    """ADC code(s) -> phase voltage(s) [V], ideal inverse."""
    return voltage_chain(cfg).to_phys(code)


def current_to_code(cfg: Config, i) -> np.ndarray:
    """Phase current(s) [A] -> ADC code(s) (int32 array)."""
    return current_chain(cfg).to_code(i)


def code_to_current(cfg: Config, code) -> np.ndarray:
    """ADC code(s) -> phase current(s) [A], ideal inverse."""
    return current_chain(cfg).to_phys(code)


# --- reports -----------------------------------------------------------------------

@dataclass(frozen=True)
class SensorReport:
    """What one channel resolves and how much room it has.

    Attributes
    ----------
    name, quantity, unit : str
        ``"v"``/``"i"``/``"ig"``, a description, ``"V"``/``"A"``.
    phys_per_lsb : float
        Ideal scale [unit/LSB].
    code_zero : float
        Code of a zero input [LSB] (not rounded).
    fs_hi, fs_lo : float
        Linear full scale, positive and negative [unit].
    linear_fs : float
        ``min(fs_hi, -fs_lo)`` [unit].
    limited_by : str
        What sets ``linear_fs``.
    clip_hi, clip_lo : float
        Where the front end saturates [unit].
    expected_peak : float
        The peak the channel must carry [unit].
    expected_what : str
        Where ``expected_peak`` comes from.
    headroom : float
        ``linear_fs / expected_peak`` (> 1: the peak fits).
    notes : tuple of str
        Warnings (a limit that lies outside the linear range, ...).
    """

    name: str
    quantity: str
    unit: str
    phys_per_lsb: float
    code_zero: float
    fs_hi: float
    fs_lo: float
    linear_fs: float
    limited_by: str
    clip_hi: float
    clip_lo: float
    expected_peak: float
    expected_what: str
    headroom: float
    notes: tuple = ()


def _report(chain: LinearChain, name: str, quantity: str, peak: float, what: str,
            notes=()) -> SensorReport:
    return SensorReport(
        name=name, quantity=quantity, unit=chain.unit,
        phys_per_lsb=chain.phys_per_lsb, code_zero=chain.code_zero,
        fs_hi=chain.fs_hi, fs_lo=chain.fs_lo, linear_fs=chain.linear_fs,
        limited_by=chain.limited_by(),
        clip_hi=min(chain.clip_hi, chain.rail_hi), clip_lo=max(chain.clip_lo, chain.rail_lo),
        expected_peak=peak, expected_what=what, headroom=chain.linear_fs / peak,
        notes=tuple(n for n in notes if n),
    )


def sensor_report(cfg: Config, *, v_margin: float = 1.15) -> dict[str, SensorReport]:
    """One :class:`SensorReport` per measured quantity.

    Parameters
    ----------
    cfg : Config
    v_margin : float, optional
        Expected PCC peak = ``v_margin`` x the reference phase peak
        (``cfg.v_ref_peak_v``) [-].

    Returns
    -------
    dict
        ``{"i": converter current, "ig": grid current, "v": PCC voltage}``
        (the order of ``ctrl_input_t``). Both currents use ``current_sensor``.
    """
    v, i = voltage_chain(cfg), current_chain(cfg)
    p = cfg.protection
    v_peak = v_margin * cfg.v_ref_peak_v
    v_note = ""
    if p.v_max_v > v.linear_fs:
        v_note = (f"protection.v_max_v = {p.v_max_v:g} V is beyond the linear range "
                  f"{v.linear_fs:.1f} V ({v.limited_by()})")
    i_peak = max(p.i_trip_a, p.i_hw_trip_a)
    i_note = ""
    if p.i_hw_trip_a > i.linear_fs:
        i_note = (f"protection.i_hw_trip_a = {p.i_hw_trip_a:g} A is beyond the ADC's "
                  f"linear range {i.linear_fs:.3f} A")
    what_i = "max(i_trip_a, i_hw_trip_a)"
    return {
        "i": _report(i, "i", "converter current", i_peak, what_i, [i_note]),
        "ig": _report(i, "ig", "grid current", i_peak, what_i, [i_note]),
        "v": _report(v, "v", "PCC voltage", v_peak, f"{v_margin:g} x v_ref_peak", [v_note]),
    }


@dataclass(frozen=True)
class HardwareTrip:
    """TLC372 window comparator references at the level-shifter output.

    Attributes
    ----------
    i_trip_a : float
        Trip current, either polarity [A].
    v_high_v, v_low_v : float
        Comparator references: the output trips above ``v_high_v`` (positive
        current) or below ``v_low_v`` (negative current) [V].
    """

    i_trip_a: float
    v_high_v: float
    v_low_v: float


def hardware_trip(cfg: Config) -> HardwareTrip:
    """Comparator thresholds ``offset +- burden * I * N / ratio * gain`` for
    ``protection.i_hw_trip_a``.

    Raises
    ------
    ConfigError
        If a threshold lies outside the level shifter's 0..vref output swing
        (the comparator could never trip on that polarity).
    """
    cs, i = cfg.current_sensor, cfg.protection.i_hw_trip_a
    dv = cs.burden_ohm * i * cs.primary_turns / cs.ratio * cs.gain
    hw = HardwareTrip(i_trip_a=i, v_high_v=cs.offset_v + dv, v_low_v=cs.offset_v - dv)
    if hw.v_low_v <= 0.0 or hw.v_high_v >= cfg.adc.vref_v:
        raise ConfigError("protection.i_hw_trip_a", i,
                          f"comparator references {hw.v_low_v:.3f} V / {hw.v_high_v:.3f} V leave "
                          f"the 0..{cfg.adc.vref_v:g} V signal range")
    return hw


@dataclass(frozen=True)
class SoftwareTrip:
    """Software overcurrent limit in ADC codes (same on every phase).

    The step trips when ``code > code_hi`` or ``code < code_lo``; every code in
    ``[code_lo, code_hi]`` maps (ideal inverse) to ``|i| <= i_trip_a``.

    Attributes
    ----------
    i_trip_a : float
        The limit [A].
    code_lo, code_hi : int
        Trip thresholds [LSB].
    i_lo_a, i_hi_a : float
        Ideal currents of ``code_lo`` and ``code_hi`` [A].
    """

    i_trip_a: float
    code_lo: int
    code_hi: int
    i_lo_a: float
    i_hi_a: float


def software_trip(cfg: Config, field: str = "i_trip_a") -> SoftwareTrip:
    """ADC thresholds of ``protection.<field>`` (``i_trip_a``: the converter current,
    ``ig_trip_a``: the grid current) on the current channels, around the nominal zero.

    Raises
    ------
    ConfigError
        If the limit lies outside the ADC's range (the step could never trip).
    """
    ch, i = current_chain(cfg), getattr(cfg.protection, field)
    hi = math.floor(ch.code_zero + i / ch.phys_per_lsb)
    lo = math.ceil(ch.code_zero - i / ch.phys_per_lsb)
    if hi >= ch.code_max or lo <= 0:
        raise ConfigError(f"protection.{field}", i, f"outside the current channel's range "
                          f"+{ch.rail_hi:.3f} / {ch.rail_lo:.3f} A")
    return SoftwareTrip(i_trip_a=i, code_lo=lo, code_hi=hi,
                        i_lo_a=float(ch.to_phys(lo)), i_hi_a=float(ch.to_phys(hi)))


def format_sensor_report(reports: dict[str, SensorReport],
                         hw: HardwareTrip | None = None,
                         sw: SoftwareTrip | None = None) -> str:
    """A plain-text table of :func:`sensor_report` (and the trip levels).

    >>> from pll_codegen.config import load_config
    >>> print(format_sensor_report(sensor_report(load_config())).splitlines()[0])
    channel  quantity           LSB            zero code  linear full scale       headroom  limited by
    """
    head = (f"{'channel':<8} {'quantity':<18} {'LSB':<14} {'zero code':<10} "
            f"{'linear full scale':<23} {'headroom':<9} limited by")
    lines = [head]
    for r in reports.values():
        lsb = f"{r.phys_per_lsb:.4g} {r.unit}"
        fs = f"+{r.fs_hi:.4g} / {r.fs_lo:.4g} {r.unit}"
        lines.append(f"{r.name:<8} {r.quantity:<18} {lsb:<14} {r.code_zero:<10.2f} "
                     f"{fs:<23} {r.headroom:<9.3f} {r.limited_by} "
                     f"(peak {r.expected_peak:.4g} {r.unit} = {r.expected_what})")
    for r in reports.values():
        lines.extend(f"note ({r.name}): {n}" for n in r.notes)
    if hw is not None:
        lines.append(f"hardware trip {hw.i_trip_a:g} A: TLC372 references "
                     f"{hw.v_low_v:.4f} V and {hw.v_high_v:.4f} V at the level-shifter output")
    if sw is not None:
        lines.append(f"software trip {sw.i_trip_a:g} A: trips when code < {sw.code_lo} "
                     f"({sw.i_lo_a:.4f} A) or code > {sw.code_hi} ({sw.i_hi_a:.4f} A)")
    return "\n".join(lines)
