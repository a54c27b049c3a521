"""Checks that run before any work: can this configuration be built and run?

:mod:`pll_codegen.config` checks every field and the relations between fields.
What needs the sensor chains, the board or the sampled loops is checked here, so
that ``generate``, ``firmware``, ``sim`` and the others refuse a configuration in
well under a second, with the field to change, instead of failing in the range
analysis or the constant packer twenty seconds later (or building it).

Every refusal is a :class:`~pll_codegen.config.ConfigError`.
"""
from __future__ import annotations

import math

from .config import Config, ConfigError

__all__ = ["check_buildable", "check_operating_point", "check_sensors"]


def check_sensors(cfg: Config) -> None:
    """The measurement chains can see what the controller and the protection need."""
    from .sensors import current_chain, hardware_trip, software_trip, vdc_chain, voltage_chain
    cs, p = cfg.current_sensor, cfg.protection
    ch = current_chain(cfg)
    if ch.clip_hi < p.i_hw_trip_a:
        raise ConfigError("current_sensor.primary_turns", cs.primary_turns,
                          f"the transducer's 150 A-turn range is +-{ch.clip_hi:.3g} A with this many turns, "
                          f"below protection.i_hw_trip_a = {p.i_hw_trip_a:g} A")
    hardware_trip(cfg)
    software_trip(cfg)
    v = voltage_chain(cfg)
    seen = min(v.clip_hi, -v.clip_lo, v.rail_hi, -v.rail_lo)
    if p.v_max_v >= seen:
        raise ConfigError("protection.v_max_v", p.v_max_v,
                          f"the voltage channel measures at most {seen:.4g} V (voltage_sensor and adc): "
                          "the over-voltage trip could never act")
    software_trip(cfg, "ig_trip_a")
    sw, w = software_trip(cfg), int(p.offset_window_lsb)
    if sw.code_lo - w <= 0 or sw.code_hi + w >= ch.code_max:
        raise ConfigError("protection.offset_window_lsb", p.offset_window_lsb,
                          f"a zero calibrated this far from the nominal one moves the overcurrent window "
                          f"[{sw.code_lo}, {sw.code_hi}] to an ADC rail (codes 0..{ch.code_max}): one side "
                          "of the trip could never act")
    dc = vdc_chain(cfg)
    if p.vdc_max_v >= min(dc.clip_hi, dc.rail_hi):
        raise ConfigError("protection.vdc_max_v", p.vdc_max_v,
                          f"the DC-link channel measures at most {min(dc.clip_hi, dc.rail_hi):.4g} V (vdc_sensor "
                          "and adc): the DC over-voltage trip could never act")
    if cfg.v_ref_peak_v >= p.v_max_v:
        raise ConfigError("reference.v_ref_v_ll_rms", cfg.reference.v_ref_v_ll_rms,
                          f"its phase peak {cfg.v_ref_peak_v:.1f} V is at or above protection.v_max_v = "
                          f"{p.v_max_v:g} V: the converter would trip at its own reference")
    if cfg.grid.vg_v >= p.v_max_v:
        raise ConfigError("grid.vg_v", cfg.grid.vg_v, f"at or above protection.v_max_v = {p.v_max_v:g} V")


def check_operating_point(cfg: Config) -> None:
    """The nominal power flow exists, its current is inside the trip, its voltage in reach."""
    from .powerflow import operating_point
    try:
        op = operating_point(cfg, cfg.reference.p_ref_w)
    except ConfigError as exc:
        raise ConfigError("reference.p_ref_w", cfg.reference.p_ref_w, exc.reason) from None
    i_pk = math.hypot(*op.i_ref)
    if not i_pk < cfg.protection.i_trip_a:
        raise ConfigError("reference.p_ref_w", cfg.reference.p_ref_w,
                          f"needs a converter current of {i_pk:.3g} A peak, not below "
                          f"protection.i_trip_a = {cfg.protection.i_trip_a:g} A")
    u = math.hypot(*op.u_dq)
    reach = cfg.converter.vdc_v / (math.sqrt(3.0) if cfg.converter.modulation == "minmax" else 2.0)
    if not u < reach:
        raise ConfigError("converter.vdc_v", cfg.converter.vdc_v,
                          f"the operating point needs a converter voltage of {u:.1f} V peak, beyond the "
                          f"modulator's reach {reach:.1f} V")


def check_buildable(cfg: Config, *, gains: bool = True) -> None:
    """Everything a command that emits or runs a controller needs, in well under a second:
    the board (clock, timer, dead time, ADC, pins, watchdog), the sensor chains, the
    operating point and (``gains``) the sampled loops' stability."""
    from .board import board_constants
    board_constants(cfg)
    check_sensors(cfg)
    check_operating_point(cfg)
    if gains:
        from .stability import check_gains
        check_gains(cfg)
