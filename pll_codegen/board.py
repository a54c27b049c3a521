"""STM32F407VG board constants derived from the configuration, and ``board_config.h``.

Everything the hand-written firmware needs as a number comes from here: the
clock tree, the TIM1 time base and dead time, the triple injected ADC layout,
the pins and the watchdog. Each function checks its inputs and raises
:class:`~pll_codegen.config.ConfigError` naming the configuration field, the
value and the reason.

Sampling and timing (docs/design.md, "Sampling and timing"). The injected conversions are
triggered by TIM1 TRGO with ``TIM1_CR2.MMS = update``: with ``RCR = 1`` the
centre-aligned counter produces one update per PWM period, at a turning point
of the counter (at the overflow, because RCR is loaded before the counter
starts; RM0090, repetition counter). The update is also the instant the
preloaded CCR1..3 become active. So the conversions start exactly at the
turning point, the ISR runs on their completion (JEOC of ADC1; the three ADCs
convert simultaneously) and the compare values it writes take effect at the
next update: one period of delay. T1_CC4 would do the same only with a fourth
compare kept at the turning point, whose event in centre-aligned mode depends
on CMS; TRGO needs no such bookkeeping.

Rank order inside each ADC: 1 converter current, 2 grid current, 3 PCC
voltage, 4 the DC link on ADC1 (``adc.ch_vdc``). The converter current is the
regulated quantity and carries the switching ripple, whose period average is
only found at the turning point: it is sampled first. The grid current (behind
the LC filter), the capacitor voltage and the DC link are smooth and tolerate
being sampled one to three conversions later. In triple injected simultaneous
mode the three sequences must have the same length (RM0090, multi ADC mode):
ADC2 and ADC3 convert their PCC-voltage channel a second time as rank 4 (a pin
they already sample, nothing new is connected; the result in JDR4 is not read).

The operator enable input (``board.enable_pin``, polarity
``board.enable_active_high``, the internal pull the other way so that an open
input means "disabled") is a plain GPIO input read by the control ISR.

Examples
--------
>>> from pll_codegen.config import load_config
>>> b = board_constants(load_config())
>>> b.tim.arr, b.tim.psc, hex(b.dead.dtg)
(2800, 0, '0xbe')
>>> b.clock.pllm, b.clock.plln, b.clock.pllp, b.clock.pllq
(4, 168, 2, 7)
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

from pll_codegen.config import Config, ConfigError
from pll_codegen.provenance import config_digest

__all__ = [
    "BOARD_CONFIG_VERSION",
    "PwmTiming",
    "DeadTime",
    "ClockTree",
    "Iwdg",
    "AdcUnit",
    "AdcLayout",
    "PinMap",
    "BoardConstants",
    "tim1_timebase",
    "dead_time",
    "clock_tree",
    "iwdg_config",
    "adc_layout",
    "tim1_pins",
    "EnablePin",
    "enable_pin",
    "board_constants",
]

#: Checked by the firmware with ``#error``: bump when a macro changes meaning.
#: 2: the Vdc rank (ADC_RANK_VDC, JL = 3), the enable input (BOARD_ENABLE_*).
BOARD_CONFIG_VERSION = 3


# --- TIM1 time base -----------------------------------------------------------------

@dataclass(frozen=True)
class PwmTiming:
    """Centre-aligned TIM1 time base: ``f = f_tim / (2 (PSC+1) ARR)``.

    Attributes
    ----------
    psc, arr, rcr : int
        Register values (RCR = 1: one update per PWM period).
    f_tim_hz, f_req_hz, f_hz : float
        Timer clock, requested and achieved PWM frequency [Hz].
    error_rel : float
        ``f_hz / f_req_hz - 1`` [-].
    """

    psc: int
    arr: int
    rcr: int
    f_tim_hz: float
    f_req_hz: float
    f_hz: float
    error_rel: float

    @property
    def tick_ns(self) -> float:
        """Counter tick [ns]."""
        return 1e9 * (self.psc + 1) / self.f_tim_hz


def tim1_timebase(f_pwm_hz: float, f_tim_hz: float, *, tol_rel: float = 1e-3,
                  min_arr: int = 100) -> PwmTiming:
    """PSC and ARR for a centre-aligned PWM frequency.

    PSC is the smallest prescaler whose ARR fits 16 bits (PSC = 0 whenever it
    can be), so the duty resolution is the finest possible.

    Parameters
    ----------
    f_pwm_hz : float
        Requested PWM (= control) frequency [Hz].
    f_tim_hz : float
        TIM1 kernel clock [Hz].
    tol_rel : float, optional
        Largest accepted relative frequency error [-] (default 0.1 %).
    min_arr : int, optional
        Smallest accepted ARR, i.e. duty resolution [counts].

    Raises
    ------
    ConfigError
        ``converter.f_pwm_hz`` when the error exceeds ``tol_rel`` or ARR is below
        ``min_arr``; the message gives the nearest reachable frequencies.
    """
    psc = max(0, math.ceil(f_tim_hz / (2.0 * f_pwm_hz * 65535.0)) - 1)
    div = 2.0 * (psc + 1)
    arr = min(65535, max(1, round(f_tim_hz / (div * f_pwm_hz))))
    f = f_tim_hz / (div * arr)
    err = f / f_pwm_hz - 1.0

    def near() -> str:
        alts = [a for a in (arr - 1, arr, arr + 1) if 1 <= a <= 65535]
        return ", ".join(f"ARR {a} -> {f_tim_hz / (div * a):.1f} Hz" for a in alts)

    if arr < min_arr:
        raise ConfigError("converter.f_pwm_hz", f_pwm_hz,
                          f"ARR = {arr} at f_TIM = {f_tim_hz / 1e6:g} MHz is below the minimum "
                          f"duty resolution of {min_arr} counts (highest allowed "
                          f"{f_tim_hz / (2.0 * min_arr):.1f} Hz)")
    if abs(err) > tol_rel:
        raise ConfigError("converter.f_pwm_hz", f_pwm_hz,
                          f"not reachable within {100 * tol_rel:g} % at f_TIM = "
                          f"{f_tim_hz / 1e6:g} MHz, PSC = {psc} (nearest: {near()})")
    return PwmTiming(psc=psc, arr=arr, rcr=1, f_tim_hz=f_tim_hz, f_req_hz=f_pwm_hz,
                     f_hz=f, error_rel=err)


# --- dead time ----------------------------------------------------------------------

@dataclass(frozen=True)
class DeadTime:
    """BDTR.DTG for a dead time.

    Attributes
    ----------
    dtg : int
        BDTR.DTG[7:0].
    encoding : int
        0: ``DTG[7]=0``, 1: ``DTG[7:6]=10``, 2: ``DTG[7:5]=110``, 3: ``DTG[7:5]=111``.
    ns_req, ns : float
        Requested and achieved dead time [ns].
    t_dts_ns : float
        Dead-time clock period (CKD = 00: one timer tick) [ns].
    """

    dtg: int
    encoding: int
    ns_req: float
    ns: float
    t_dts_ns: float


def _dtg_ticks(dtg: int) -> tuple[int, int]:
    """(dead time in t_DTS, encoding) of one DTG value (RM0090, TIMx_BDTR)."""
    if dtg & 0x80 == 0:
        return dtg & 0x7F, 0
    if dtg & 0xC0 == 0x80:
        return (64 + (dtg & 0x3F)) * 2, 1
    if dtg & 0xE0 == 0xC0:
        return (32 + (dtg & 0x1F)) * 8, 2
    return (32 + (dtg & 0x1F)) * 16, 3


def dead_time(dead_time_ns: float, f_tim_hz: float, *,
              min_dead_time_ns: float = 500.0) -> DeadTime:
    """The DTG value whose dead time is closest to ``dead_time_ns``.

    Ties go to the longer dead time (the safe side).

    Parameters
    ----------
    dead_time_ns : float
        Requested dead time [ns].
    f_tim_hz : float
        TIM1 clock; with CKD = 00, ``t_DTS = 1 / f_tim_hz`` [Hz].
    min_dead_time_ns : float, optional
        Refuse anything shorter [ns]. 500 ns covers the HCPL-3120's
        propagation-delay spread and pulse-width distortion; not a config field.

    Raises
    ------
    ConfigError
        ``board.dead_time_ns`` above the largest encodable value or below
        ``min_dead_time_ns``.
    """
    t_ns = 1e9 / f_tim_hz
    longest = _dtg_ticks(0xFF)[0] * t_ns
    if dead_time_ns > longest * (1 + 1e-9):
        raise ConfigError("board.dead_time_ns", dead_time_ns,
                          f"above the largest encodable dead time {longest:.0f} ns "
                          f"at t_DTS = {t_ns:.3f} ns")
    if dead_time_ns < min_dead_time_ns:
        raise ConfigError("board.dead_time_ns", dead_time_ns,
                          f"below the minimum {min_dead_time_ns:g} ns for the HCPL-3120 gate "
                          "drivers (propagation-delay spread and pulse-width distortion)")
    best = min(range(256), key=lambda d: (abs(_dtg_ticks(d)[0] * t_ns - dead_time_ns),
                                          -_dtg_ticks(d)[0]))
    ticks, enc = _dtg_ticks(best)
    return DeadTime(dtg=best, encoding=enc, ns_req=dead_time_ns, ns=ticks * t_ns, t_dts_ns=t_ns)


# --- clock tree ---------------------------------------------------------------------

@dataclass(frozen=True)
class ClockTree:
    """HSE -> PLL -> SYSCLK and the bus, flash and ADC settings (RM0090 section 6).

    Attributes
    ----------
    hse_hz, vco_in_hz, vco_hz, sysclk_hz, usb_hz : float
        [Hz]. ``usb_hz = vco / PLLQ``; USB needs 48 MHz exactly (``usb_ok``).
    pllm, plln, pllp, pllq : int
        PLL dividers (PLLP as the divisor 2/4/6/8).
    hpre, ppre1, ppre2 : int
        AHB, APB1, APB2 divisors.
    hclk_hz, pclk1_hz, pclk2_hz, tim1_hz : float
        Bus and TIM1 clocks [Hz]. TIM1 on APB2 runs at 2 x PCLK2 when PPRE2 != 1.
    flash_ws : int
        FLASH_ACR.LATENCY at 2.7-3.6 V.
    adcpre : int
        ADC prescaler (2/4/6/8) from PCLK2; ``adc_hz`` <= 36 MHz.
    """

    hse_hz: float
    pllm: int
    plln: int
    pllp: int
    pllq: int
    vco_in_hz: float
    vco_hz: float
    sysclk_hz: float
    usb_hz: float
    usb_ok: bool
    hpre: int
    ppre1: int
    ppre2: int
    hclk_hz: float
    pclk1_hz: float
    pclk2_hz: float
    tim1_hz: float
    flash_ws: int
    adcpre: int
    adc_hz: float

    @property
    def pllp_bits(self) -> int:
        """RCC_PLLCFGR.PLLP field: 0..3 for /2, /4, /6, /8."""
        return self.pllp // 2 - 1

    @property
    def hpre_bits(self) -> int:
        """RCC_CFGR.HPRE field."""
        return 0 if self.hpre == 1 else 0x8 + int(math.log2(self.hpre)) - 1

    @property
    def ppre1_bits(self) -> int:
        """RCC_CFGR.PPRE1 field."""
        return _ppre_bits(self.ppre1)

    @property
    def ppre2_bits(self) -> int:
        """RCC_CFGR.PPRE2 field."""
        return _ppre_bits(self.ppre2)

    @property
    def adcpre_bits(self) -> int:
        """ADC_CCR.ADCPRE field."""
        return self.adcpre // 2 - 1


def _ppre_bits(div: int) -> int:
    return 0 if div == 1 else 0x4 + int(math.log2(div)) - 1


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(abs(a), abs(b))


def clock_tree(hse_hz: float, sysclk_hz: float) -> ClockTree:
    """PLL and bus settings for ``sysclk_hz`` from the crystal ``hse_hz``.

    Constraints (RM0090 RCC_PLLCFGR, DS8626): 2 <= PLLM <= 63 with a VCO input
    of 1-2 MHz (2 MHz preferred: less jitter), 50 <= PLLN <= 432 with a VCO of
    100-432 MHz, PLLP in 2/4/6/8, 2 <= PLLQ <= 15 (48 MHz for USB preferred);
    APB1 <= 42 MHz, APB2 <= 84 MHz, ADC clock <= 36 MHz. The APB2 prescaler is
    1 or 2, so TIM1 always runs at SYSCLK.

    Raises
    ------
    ConfigError
        ``board.hse_hz`` if no PLL setting gives ``sysclk_hz`` exactly.
    """
    cands = []
    for m in range(2, 64):
        vin = hse_hz / m
        if not 1e6 <= vin <= 2e6:
            continue
        for p in (2, 4, 6, 8):
            n = round(sysclk_hz * p / vin)
            vco = vin * n
            if not (50 <= n <= 432 and 100e6 <= vco <= 432e6 and _close(vco / p, sysclk_hz)):
                continue
            q = min(range(2, 16), key=lambda q: (vco / q > 48e6, abs(vco / q - 48e6)))
            cands.append((not _close(vco / q, 48e6), -vin, p, m, n, q))
    if not cands:
        raise ConfigError("board.hse_hz", hse_hz,
                          f"no PLLM/PLLN/PLLP gives board.sysclk_hz = {sysclk_hz / 1e6:g} MHz "
                          "exactly with a VCO input of 1-2 MHz (e.g. 8, 12, 16 or 25 MHz do "
                          "for 168 MHz)")
    _, _, p, m, n, q = min(cands)
    vin = hse_hz / m
    vco = vin * n
    sysclk = vco / p
    ppre1 = next(d for d in (1, 2, 4, 8, 16) if sysclk / d <= 42e6)
    ppre2 = 1 if sysclk <= 84e6 else 2
    pclk2 = sysclk / ppre2
    adcpre = next(d for d in (2, 4, 6, 8) if pclk2 / d <= 36e6)
    return ClockTree(
        hse_hz=hse_hz, pllm=m, plln=n, pllp=p, pllq=q, vco_in_hz=vin, vco_hz=vco,
        sysclk_hz=sysclk, usb_hz=vco / q, usb_ok=_close(vco / q, 48e6),
        hpre=1, ppre1=ppre1, ppre2=ppre2, hclk_hz=sysclk, pclk1_hz=sysclk / ppre1,
        pclk2_hz=pclk2, tim1_hz=pclk2 if ppre2 == 1 else 2 * pclk2,
        flash_ws=max(0, math.ceil(sysclk / 30e6) - 1), adcpre=adcpre, adc_hz=pclk2 / adcpre,
    )


# --- independent watchdog -----------------------------------------------------------

@dataclass(frozen=True)
class Iwdg:
    """IWDG prescaler and reload: ``T = 4 * 2**PR * (RLR + 1) / f_LSI``.

    Attributes
    ----------
    pr, rlr : int
        IWDG_PR (0..6) and IWDG_RLR (0..4095).
    timeout_ms, timeout_min_ms, timeout_max_ms : float
        Timeout at the typical, fastest and slowest LSI [ms].
    """

    pr: int
    rlr: int
    timeout_ms: float
    timeout_min_ms: float
    timeout_max_ms: float


def iwdg_config(timeout_ms: float, *, period_s: float | None = None, f_lsi_hz: float = 32e3,
                f_lsi_min_hz: float = 17e3, f_lsi_max_hz: float = 47e3) -> Iwdg:
    """PR and RLR for ``timeout_ms`` at the typical LSI (finest prescaler).

    Parameters
    ----------
    timeout_ms : float
        Wanted timeout at ``f_lsi_hz`` [ms].
    period_s : float, optional
        Refresh period (the control ISR); the shortest timeout (fastest LSI)
        must exceed two of them [s].
    f_lsi_hz, f_lsi_min_hz, f_lsi_max_hz : float, optional
        LSI typical / min / max (DS8626: 32 / 17 / 47 kHz, to verify) [Hz].

    Raises
    ------
    ConfigError
        ``board.iwdg_timeout_ms`` out of the 12-bit reload range or too short.
    """
    ticks = timeout_ms * 1e-3 * f_lsi_hz / 4.0
    pr = next((p for p in range(7) if round(ticks / 2 ** p) <= 4096), None)
    if pr is None:
        raise ConfigError("board.iwdg_timeout_ms", timeout_ms,
                          f"above the longest IWDG timeout {4 * 256 * 4096 / f_lsi_hz * 1e3:.0f} ms")
    rlr = round(ticks / 2 ** pr) - 1
    if rlr < 0:
        raise ConfigError("board.iwdg_timeout_ms", timeout_ms,
                          f"below the shortest IWDG timeout {4e3 / f_lsi_hz:.3f} ms")
    t = 4 * 2 ** pr * (rlr + 1) * 1e3
    out = Iwdg(pr=pr, rlr=rlr, timeout_ms=t / f_lsi_hz, timeout_min_ms=t / f_lsi_max_hz,
               timeout_max_ms=t / f_lsi_min_hz)
    if period_s is not None and out.timeout_min_ms * 1e-3 < 2 * period_s:
        raise ConfigError("board.iwdg_timeout_ms", timeout_ms,
                          f"shortest timeout {out.timeout_min_ms:.3f} ms (LSI {f_lsi_max_hz / 1e3:g} kHz) "
                          f"is under two control periods ({2e3 * period_s:.3f} ms)")
    return out


# --- pins ---------------------------------------------------------------------------

#: ADC channel -> pin on the STM32F407VG (LQFP100), from ST's pin data.
ADC_PINS = {0: "PA0", 1: "PA1", 2: "PA2", 3: "PA3", 4: "PA4", 5: "PA5", 6: "PA6", 7: "PA7",
            8: "PB0", 9: "PB1", 10: "PC0", 11: "PC1", 12: "PC2", 13: "PC3", 14: "PC4", 15: "PC5"}
#: ADC3's IN4-IN9 and IN14-15 are on port F, which the LQFP100 does not have.
ADC3_CHANNELS = (0, 1, 2, 3, 10, 11, 12, 13)
#: TIM1 signals on AF1 and the pins that carry them on the STM32F407VG (LQFP100).
TIM1_AF1 = {"CH1": ("PA8", "PE9"), "CH2": ("PA9", "PE11"), "CH3": ("PA10", "PE13"),
            "CH1N": ("PA7", "PB13", "PE8"), "CH2N": ("PB0", "PB14", "PE10"),
            "CH3N": ("PB1", "PB15", "PE12"), "BKIN": ("PA6", "PB12", "PE15")}
PWM_SIGNALS = ("CH1", "CH2", "CH3", "CH1N", "CH2N", "CH3N")
PORTS = "ABCDE"


def _pin(name: str) -> tuple[int, int]:
    """'PE9' -> (port index 4, pin 9)."""
    m = re.fullmatch(r"P([A-E])(\d{1,2})", name)
    if not m or int(m.group(2)) > 15:
        raise ValueError(name)
    return PORTS.index(m.group(1)), int(m.group(2))


@dataclass(frozen=True)
class PinMap:
    """The TIM1 pins in CH1, CH2, CH3, CH1N, CH2N, CH3N order, and BKIN."""

    pwm: tuple[str, ...]
    bkin: str


def _check_pin(field: str, value: str, pin: str, signal: str) -> None:
    if pin not in TIM1_AF1[signal]:
        raise ConfigError(field, value, f"{pin} cannot carry TIM1_{signal} (AF1); on the "
                          f"STM32F407VG it is on {' or '.join(TIM1_AF1[signal])}")


def tim1_pins(pwm_pins: str, bkin_pin: str) -> PinMap:
    """Parse and check ``board.pwm_pins`` and ``board.bkin_pin`` (AF1 pins).

    The pin sets of the TIM1 signals are disjoint, so a valid list cannot use a
    pin twice.

    Raises
    ------
    ConfigError
        A list that is not six pins, or a pin that cannot carry its TIM1 signal.
    """
    pins = tuple(p.strip().upper() for p in pwm_pins.split(","))
    if len(pins) != len(PWM_SIGNALS):
        raise ConfigError("board.pwm_pins", pwm_pins,
                          "needs six pins: " + ", ".join(PWM_SIGNALS))
    for pin, signal in zip(pins, PWM_SIGNALS):
        _check_pin("board.pwm_pins", pwm_pins, pin, signal)
    bkin = bkin_pin.strip().upper()
    _check_pin("board.bkin_pin", bkin_pin, bkin, "BKIN")
    return PinMap(pwm=pins, bkin=bkin)


#: SWD (PA13 SWDIO, PA14 SWCLK) and the SWO trace output (PB3): never an enable input
DEBUG_PINS = {"PA13": "SWDIO", "PA14": "SWCLK", "PB3": "SWO"}


@dataclass(frozen=True)
class EnablePin:
    """The operator enable input: a GPIO input with its internal pull.

    Attributes
    ----------
    pin : str
        e.g. ``"PD0"``.
    port, index : int
        Port (A = 0) and pin number.
    active_high : bool
        True: a high level enables (pull-down); False: low enables (pull-up).
    """

    pin: str
    port: int
    index: int
    active_high: bool


def enable_pin(name: str, active_high: bool, taken: dict[str, str]) -> EnablePin:
    """Parse and check ``board.enable_pin`` against the pins already used.

    Raises
    ------
    ConfigError
        ``board.enable_pin``: not a pin of ports A..E, a SWD/SWO pin, or a pin
        already used (an ADC input, a TIM1 output, BKIN; ``taken``: pin -> field).
    """
    pin = name.strip().upper()
    try:
        port, index = _pin(pin)
    except ValueError:
        raise ConfigError("board.enable_pin", name, "not a pin of the STM32F407VG (LQFP100): "
                          "P<port A..E><0..15>, e.g. PD0") from None
    if pin in DEBUG_PINS:
        raise ConfigError("board.enable_pin", name, f"{pin} is {DEBUG_PINS[pin]} (the debug port): "
                          "the debugger would lose the chip")
    if pin in taken:
        raise ConfigError("board.enable_pin", name, f"{pin} is already used by {taken[pin]}")
    return EnablePin(pin=pin, port=port, index=index, active_high=bool(active_high))


# --- the operator link's USART --------------------------------------------------------

#: USART -> (base address, IRQ number, APB bus, RCC enable bit, alternate function,
#: TX pins, RX pins) on the STM32F407VG (LQFP100; RM0090 memory map and vector table,
#: datasheet DS8626 table 9). USART6's PG14/PG9 are not on the LQFP100.
USARTS = {
    "USART1": (0x40011000, 37, 2, 4, 7, ("PA9", "PB6"), ("PA10", "PB7")),
    "USART2": (0x40004400, 38, 1, 17, 7, ("PA2", "PD5"), ("PA3", "PD6")),
    "USART3": (0x40004800, 39, 1, 18, 7, ("PB10", "PC10", "PD8"), ("PB11", "PC11", "PD9")),
    "USART6": (0x40011400, 71, 2, 5, 8, ("PC6",), ("PC7",)),
}
#: USART -> (DMA controller, stream, channel) of its receiver (RM0090 tables 42 and 43:
#: USART1_RX DMA2 stream 2 channel 4, USART2_RX DMA1 stream 5 channel 4, USART3_RX DMA1
#: stream 1 channel 4, USART6_RX DMA2 stream 1 channel 5)
USART_RX_DMA = {"USART1": (2, 2, 4), "USART2": (1, 5, 4), "USART3": (1, 1, 4), "USART6": (2, 1, 5)}
#: DMA controller -> (base address, RCC_AHB1ENR bit)
DMAS = {1: (0x40026000, 21), 2: (0x40026400, 22)}
#: the largest baud-rate error the link accepts (both ends' errors add; 8N1 tolerates about 4 %)
LINK_BAUD_TOL = 0.02


@dataclass(frozen=True)
class LinkUart:
    """The operator link's USART: pins, interrupt, divider (16x oversampling).

    Attributes
    ----------
    name : str
        ``"USART1"`` etc.
    base, irq : int
        Register base address and interrupt number.
    apb : int
        The bus (1 or 2) whose clock ``pclk_hz`` drives it; ``rcc_bit``: its enable bit in
        RCC_APB1ENR or RCC_APB2ENR.
    af : int
        The alternate function of its pins.
    tx, rx : tuple[str, int, int]
        Pin name, port index, pin number.
    brr : int
        USART_BRR: ``round(pclk / baud)`` (mantissa and 4-bit fraction together).
    baud, baud_actual, error : float
        The configured rate, the one the divider gives, their relative difference.
    dma, dma_stream, dma_channel : int
        The receiver's DMA controller (1, 2), stream and channel.
    """

    name: str
    base: int
    irq: int
    apb: int
    rcc_bit: int
    af: int
    tx: tuple
    rx: tuple
    pclk_hz: float
    brr: int
    baud: float
    baud_actual: float
    error: float
    dma: int = 2
    dma_stream: int = 2
    dma_channel: int = 4

    @property
    def dma_base(self) -> int:
        return DMAS[self.dma][0]

    @property
    def dma_rcc_bit(self) -> int:
        return DMAS[self.dma][1]


def _link_pin(field: str, value: str, allowed: tuple[str, ...], usart: str, signal: str,
              taken: dict[str, str]) -> tuple:
    pin = value.strip().upper()
    if pin in DEBUG_PINS:
        raise ConfigError(field, value, f"{pin} is {DEBUG_PINS[pin]} (the debug port): the debugger would lose the chip")
    if pin not in allowed:
        raise ConfigError(field, value, f"{pin} cannot carry {usart}_{signal}; on the STM32F407VG (LQFP100) it is on "
                          f"{' or '.join(allowed)}")
    if pin in taken:
        raise ConfigError(field, value, f"{pin} is already used by {taken[pin]}")
    port, n = _pin(pin)
    return pin, port, n


def link_uart(usart: str, tx_pin: str, rx_pin: str, baud: int, clock: "ClockTree",
              taken: dict[str, str]) -> LinkUart:
    """Parse and check the link's USART, pins and rate (``board.link_*``).

    Raises
    ------
    ConfigError
        A USART the chip does not have, a pin that cannot carry its signal or is already
        used (``taken``: pin -> field) or is a debug pin, or a rate the divider cannot make
        within 2 %.
    """
    if usart not in USARTS:
        raise ConfigError("board.link_usart", usart, "must be one of " + ", ".join(USARTS))
    base, irq, apb, bit, af, txs, rxs = USARTS[usart]
    tx = _link_pin("board.link_tx_pin", tx_pin, txs, usart, "TX", taken)
    rx = _link_pin("board.link_rx_pin", rx_pin, rxs, usart, "RX", {**taken, tx[0]: "board.link_tx_pin"})
    pclk = clock.pclk1_hz if apb == 1 else clock.pclk2_hz
    brr = int(round(pclk / baud))
    if brr < 16:
        raise ConfigError("board.link_baud", baud, f"{usart} on APB{apb} ({pclk / 1e6:g} MHz) reaches at most "
                          f"{pclk / 16:.0f} baud at 16x oversampling")
    actual = pclk / brr
    err = actual / baud - 1.0
    if abs(err) > LINK_BAUD_TOL:
        raise ConfigError("board.link_baud", baud, f"{usart}'s divider gives {actual:.0f} baud from "
                          f"{pclk / 1e6:g} MHz, {100 * err:+.2f} % off (at most {100 * LINK_BAUD_TOL:g} %)")
    dma, stream, channel = USART_RX_DMA[usart]
    return LinkUart(name=usart, base=base, irq=irq, apb=apb, rcc_bit=bit, af=af, tx=tx, rx=rx, pclk_hz=pclk,
                    brr=brr, baud=float(baud), baud_actual=actual, error=err, dma=dma, dma_stream=stream,
                    dma_channel=channel)


# --- ADC ----------------------------------------------------------------------------

#: Sample time (cycles) -> SMPx code (RM0090 ADC_SMPR1/2).
SMP_CODES = {3: 0, 15: 1, 28: 2, 56: 3, 84: 4, 112: 5, 144: 6, 480: 7}
#: Rank order of the injected sequence: (signal, config fields for ADC1..3).
RANKS = (("i", ("ch_ia", "ch_ib", "ch_ic")),
         ("ig", ("ch_iga", "ch_igb", "ch_igc")),
         ("v", ("ch_va", "ch_vb", "ch_vc")))
JEXTSEL_T1_TRGO = 1
TIM_MMS_UPDATE = 2
#: ADC1's fourth rank: the DC link (adc.ch_vdc); ADC2/3 repeat their rank-3 channel
VDC_RANK = 4


@dataclass(frozen=True)
class AdcUnit:
    """One ADC's injected sequence (phase a on ADC1, b on ADC2, c on ADC3)."""

    index: int
    channels: tuple[int, ...]
    pins: tuple[str, ...]
    jsqr: int
    smpr1: int
    smpr2: int


@dataclass(frozen=True)
class AdcLayout:
    """Triple injected simultaneous layout.

    Attributes
    ----------
    units : tuple of AdcUnit
        ADC1, ADC2, ADC3.
    ranks : tuple of str
        Signal of rank 1, 2, 3, 4 (= JDR1..JDR4) on ADC1; ``"vdc"`` is rank 4 on
        ADC1 only (ADC2 and ADC3 repeat their rank-3 channel there, unread).
    vdc_channel, vdc_pin : int, str
        The DC-link input of ADC1 (rank 4).
    sample_cycles : int
        Sample time [ADC cycles].
    seq_ns : float
        Duration of one injected sequence [ns].
    """

    units: tuple[AdcUnit, ...]
    ranks: tuple[str, ...]
    sample_cycles: int
    seq_ns: float
    vdc_channel: int = 10
    vdc_pin: str = "PC0"


def _jsqr(channels: tuple[int, ...]) -> int:
    """JSQR for a sequence: with N conversions the hardware uses JSQ(5-N)..JSQ4."""
    n = len(channels)
    val = (n - 1) << 20                      # JL = N - 1
    for k, ch in enumerate(channels):        # rank k+1 -> JSQ(5-N+k), at bit 5*(4-N+k)
        val |= ch << (5 * (4 - n + k))
    return val


def _smpr(channels: tuple[int, ...], code: int) -> tuple[int, int]:
    """SMPR1 (SMP10..18 at 3*(ch-10)), SMPR2 (SMP0..9 at 3*ch)."""
    s1 = s2 = 0
    for ch in channels:
        if ch >= 10:
            s1 |= code << (3 * (ch - 10))
        else:
            s2 |= code << (3 * ch)
    return s1, s2


def adc_layout(cfg: Config, clock: ClockTree, *, taken: dict[str, str] | None = None) -> AdcLayout:
    """Check the ten channels and build JSQR/SMPR for ADC1..3 (four ranks each).

    Parameters
    ----------
    cfg : Config
    clock : ClockTree
        For the ADC clock (sequence duration).
    taken : dict, optional
        Pins already used (pin -> field), e.g. by TIM1.

    Raises
    ------
    ConfigError
        ``adc.ch_*``: a channel ADC3 cannot reach on the LQFP100, a pin used
        twice; ``adc.sample_cycles``: a sequence longer than half the PWM period.
    """
    a = cfg.adc
    used = dict(taken or {})
    units = []
    for unit in range(3):
        chans, pins = [], []
        for _, fields in RANKS:
            field = fields[unit]
            ch = getattr(a, field)
            if unit == 2 and ch not in ADC3_CHANNELS:
                raise ConfigError(f"adc.{field}", ch,
                                  f"ADC3 has no pin for IN{ch} on the STM32F407VG (LQFP100): it "
                                  "reaches IN0-3 (PA0-3) and IN10-13 (PC0-3) only")
            pin = ADC_PINS[ch]
            if pin in used:
                raise ConfigError(f"adc.{field}", ch, f"IN{ch} is {pin}, already used by {used[pin]}")
            used[pin] = f"adc.{field}"
            chans.append(ch)
            pins.append(pin)
        if unit == 0:                        # rank 4 of ADC1: the DC link
            ch = a.ch_vdc
            pin = ADC_PINS[ch]
            if pin in used:
                raise ConfigError("adc.ch_vdc", ch, f"IN{ch} is {pin}, already used by {used[pin]}")
            used[pin] = "adc.ch_vdc"
            chans.append(ch)
            pins.append(pin)
        else:                                # the same sequence length: rank 3 converted again
            chans.append(chans[-1])
            pins.append(pins[-1])
        chans_t = tuple(chans)
        s1, s2 = _smpr(chans_t, SMP_CODES[a.sample_cycles])
        units.append(AdcUnit(index=unit + 1, channels=chans_t, pins=tuple(pins),
                             jsqr=_jsqr(chans_t), smpr1=s1, smpr2=s2))
    # 12-bit conversion = sample time + 12 ADC cycles (RM0090).
    seq_ns = VDC_RANK * (a.sample_cycles + 12) / clock.adc_hz * 1e9
    if seq_ns * 1e-9 >= 0.5 / cfg.converter.f_pwm_hz:
        raise ConfigError("adc.sample_cycles", a.sample_cycles,
                          f"the injected sequence takes {seq_ns / 1e3:.2f} us, more than half "
                          f"the PWM period {0.5e6 / cfg.converter.f_pwm_hz:.2f} us: no time left "
                          "for the control step")
    return AdcLayout(units=tuple(units), ranks=tuple(r for r, _ in RANKS) + ("vdc",),
                     sample_cycles=a.sample_cycles, seq_ns=seq_ns, vdc_channel=a.ch_vdc,
                     vdc_pin=ADC_PINS[a.ch_vdc])


# --- everything together ------------------------------------------------------------

@dataclass(frozen=True)
class BoardConstants:
    """All board constants of one configuration (what ``board_config.h`` holds)."""

    source: str
    config_sha256: str          #: :func:`pll_codegen.provenance.config_digest` of the configuration
    clock: ClockTree
    tim: PwmTiming
    dead: DeadTime
    bkp: int
    pins: PinMap
    adc: AdcLayout
    iwdg: Iwdg
    enable: EnablePin = EnablePin("PD0", 3, 0, True)
    link: LinkUart | None = None

    @property
    def isr_cycle_budget(self) -> int:
        """CPU cycles per control period."""
        return int(self.clock.hclk_hz / self.tim.f_hz)

    def port_masks(self) -> dict[str, tuple[int, int]]:
        """Per port A..E: (TIM1 PWM output mask, analog input mask)."""
        masks = {p: [0, 0] for p in PORTS}
        for pin in self.pins.pwm:
            port, n = _pin(pin)
            masks[PORTS[port]][0] |= 1 << n
        for u in self.adc.units:
            for pin in u.pins:
                port, n = _pin(pin)
                masks[PORTS[port]][1] |= 1 << n
        return {p: (m[0], m[1]) for p, m in masks.items()}


def board_constants(cfg: Config, *, f_tol_rel: float = 1e-3, min_arr: int = 100,
                    min_dead_time_ns: float = 500.0) -> BoardConstants:
    """Derive and check every board constant of ``cfg``.

    Keyword arguments are forwarded to :func:`tim1_timebase` and :func:`dead_time`.
    """
    b = cfg.board
    clock = clock_tree(b.hse_hz, b.sysclk_hz)
    tim = tim1_timebase(cfg.converter.f_pwm_hz, clock.tim1_hz, tol_rel=f_tol_rel, min_arr=min_arr)
    dead = dead_time(b.dead_time_ns, clock.tim1_hz, min_dead_time_ns=min_dead_time_ns)
    pins = tim1_pins(b.pwm_pins, b.bkin_pin)
    # The TIM1 signals' pin sets are disjoint, so TIM1 pins cannot collide among
    # themselves; the ADC inputs can collide with them (PA6, PA7, PB0, PB1).
    taken = {pin: "board.pwm_pins" for pin in pins.pwm}
    taken[pins.bkin] = "board.bkin_pin"
    adc = adc_layout(cfg, clock, taken=taken)
    for u in adc.units:
        fields = [f[u.index - 1] for _, f in RANKS] + ["ch_vdc"]
        for pin, field in zip(u.pins, fields):
            taken.setdefault(pin, f"adc.{field}")
    enable = enable_pin(b.enable_pin, b.enable_active_high, taken)
    taken[enable.pin] = "board.enable_pin"
    link = link_uart(b.link_usart, b.link_tx_pin, b.link_rx_pin, b.link_baud, clock, taken)
    iwdg = iwdg_config(b.iwdg_timeout_ms, period_s=1.0 / tim.f_hz)
    return BoardConstants(source=cfg.source, config_sha256=config_digest(cfg), clock=clock, tim=tim,
                          dead=dead, bkp=int(b.bkin_active_high), pins=pins, adc=adc, iwdg=iwdg,
                          enable=enable, link=link)
