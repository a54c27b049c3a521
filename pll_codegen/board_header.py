"""``board_config.h``: the board constants of :mod:`pll_codegen.board` as C macros.

The emission side of the board: :mod:`pll_codegen.board` derives and checks the
numbers (a fact of the configuration that the float model and the plant need too),
this module lays them out through the shared template environment.
"""
from __future__ import annotations

from .board import (BOARD_CONFIG_VERSION, JEXTSEL_T1_TRGO, PWM_SIGNALS, TIM_MMS_UPDATE, BoardConstants, _pin,
                    board_constants)
from .config import Config
from .facts import facts_for
from .provenance import banner
from .templating import template_environment

__all__ = ["TEMPLATE", "render_board_config_h"]

TEMPLATE = "board_config.h.jinja"


def _smp_comment(channels: tuple[int, ...], high: bool, cycles: int) -> str:
    used = list(dict.fromkeys(ch for ch in channels if (ch >= 10) == high))
    return (", ".join(f"SMP{ch}" for ch in used) + f" = {cycles} cycles") if used else "no channel"


def _sections(bc: BoardConstants) -> list[tuple[str, list[tuple[str, str, str]]]]:
    """(title, [(macro, C value, comment)]) in header order."""
    c, t, d, a, w = bc.clock, bc.tim, bc.dead, bc.adc, bc.iwdg
    mhz = lambda f: f"{f / 1e6:g} MHz"  # noqa: E731
    clock = [
        ("BOARD_HSE_HZ", f"{int(c.hse_hz)}u", f"crystal {mhz(c.hse_hz)}"),
        ("RCC_PLL_M", f"{c.pllm}u", f"PLLM: VCO input {mhz(c.vco_in_hz)}"),
        ("RCC_PLL_N", f"{c.plln}u", f"PLLN: VCO output {mhz(c.vco_hz)}"),
        ("RCC_PLL_P", f"{c.pllp}u", f"PLLP divisor: SYSCLK {mhz(c.sysclk_hz)}"),
        ("RCC_PLL_P_BITS", f"{c.pllp_bits}u", f"RCC_PLLCFGR.PLLP field for /{c.pllp}"),
        ("RCC_PLL_Q", f"{c.pllq}u", f"PLLQ: USB/SDIO clock {mhz(c.usb_hz)}"
                                    + ("" if c.usb_ok else " (not 48 MHz: no USB)")),
        ("RCC_HPRE_BITS", f"0x{c.hpre_bits:X}u", f"AHB /{c.hpre}: HCLK {mhz(c.hclk_hz)}"),
        ("RCC_PPRE1_BITS", f"0x{c.ppre1_bits:X}u", f"APB1 /{c.ppre1}: PCLK1 {mhz(c.pclk1_hz)} (<= 42 MHz)"),
        ("RCC_PPRE2_BITS", f"0x{c.ppre2_bits:X}u", f"APB2 /{c.ppre2}: PCLK2 {mhz(c.pclk2_hz)} (<= 84 MHz)"),
        ("FLASH_LATENCY_WS", f"{c.flash_ws}u", f"flash wait states at {mhz(c.hclk_hz)}, 2.7-3.6 V"),
        ("BOARD_SYSCLK_HZ", f"{int(c.sysclk_hz)}u", f"SYSCLK = HCLK {mhz(c.sysclk_hz)}"),
        ("BOARD_PCLK1_HZ", f"{int(c.pclk1_hz)}u", f"APB1 clock {mhz(c.pclk1_hz)}"),
        ("BOARD_PCLK2_HZ", f"{int(c.pclk2_hz)}u", f"APB2 clock {mhz(c.pclk2_hz)}"),
        ("BOARD_TIM1_CLK_HZ", f"{int(c.tim1_hz)}u",
         f"TIM1 clock {mhz(c.tim1_hz)}" + (" (APB2 prescaler != 1: 2 x PCLK2)" if c.ppre2 != 1 else "")),
    ]
    tim = [
        ("TIM1_PSC", f"{t.psc}u", f"prescaler: tick {t.tick_ns:.3f} ns"),
        ("PWM_ARR", f"{t.arr}u", f"centre-aligned period 2 x ARR ticks: {t.f_hz:.3f} Hz "
                                 f"(requested {t.f_req_hz:g} Hz, error {t.error_rel * 1e6:.0f} ppm)"),
        ("TIM1_RCR", f"{t.rcr}u", "repetition: one update (and TRGO) per PWM period"),
        ("PWM_FREQ_HZ", repr(float(t.f_hz)), "achieved PWM = control frequency [Hz]"),
        ("ISR_CYCLE_BUDGET", f"{bc.isr_cycle_budget}u", "CPU cycles per control period"),
        ("TIM1_BDTR_DTG", f"0x{d.dtg:02X}u", f"dead time {d.ns:.1f} ns (requested {d.ns_req:g} ns, "
                                             f"encoding {d.encoding}, t_DTS {d.t_dts_ns:.3f} ns)"),
        ("TIM1_BDTR_BKP", f"{bc.bkp}u", "BKIN active " + ("high" if bc.bkp else "low")),
        ("TIM1_MMS_BITS", f"{TIM_MMS_UPDATE}u", "TRGO = update event (the ADC trigger)"),
    ]
    rank_names = {"i": "converter current", "ig": "grid current", "v": "PCC voltage",
                  "vdc": f"DC link (ADC1 only: IN{a.vdc_channel} {a.vdc_pin}; ADC2/3 repeat rank 3, unread)"}
    adc = [
        ("ADC_ADCPRE_BITS", f"{c.adcpre_bits}u", f"ADC clock PCLK2/{c.adcpre} = {mhz(c.adc_hz)}"),
        ("ADC_JEXTSEL_BITS", f"{JEXTSEL_T1_TRGO}u", "injected trigger T1_TRGO (ADC1, rising edge)"),
        ("ADC_SEQ_NS", f"{round(a.seq_ns)}u",
         f"injected sequence: {len(a.ranks)} x ({a.sample_cycles} + 12) ADC cycles"),
    ]
    adc += [(f"ADC_RANK_{r.upper()}", f"{k + 1}u", f"{rank_names[r]}: rank {k + 1}, read from JDR{k + 1}")
            for k, r in enumerate(a.ranks)]
    for u in a.units:
        what = ", ".join(f"IN{ch} {pin}" for ch, pin in zip(u.channels, u.pins))
        phase = "abc"[u.index - 1]
        adc += [
            (f"ADC{u.index}_JSQR_VALUE", f"0x{u.jsqr:08X}u",
             f"phase {phase}, JL = {len(u.channels) - 1}, JSQ{5 - len(u.channels)}..JSQ4 = {what}"),
            (f"ADC{u.index}_SMPR1_VALUE", f"0x{u.smpr1:08X}u", _smp_comment(u.channels, True, a.sample_cycles)),
            (f"ADC{u.index}_SMPR2_VALUE", f"0x{u.smpr2:08X}u", _smp_comment(u.channels, False, a.sample_cycles)),
        ]
    masks = bc.port_masks()
    pins = [(f"BOARD_GPIO{p}_PWM_MASK", f"0x{m[0]:04X}u",
             "TIM1 AF1 outputs: " + (" ".join(f"P{p}{n}" for n in range(16) if m[0] >> n & 1) or "none"))
            for p, m in masks.items()]
    pins += [(f"BOARD_GPIO{p}_ANALOG_MASK", f"0x{m[1]:04X}u",
              "ADC inputs: " + (" ".join(f"P{p}{n}" for n in range(16) if m[1] >> n & 1) or "none"))
             for p, m in masks.items()]
    port, pin = _pin(bc.pins.bkin)
    pins += [
        ("BOARD_BKIN_PORT", f"{port}u", f"TIM1 BKIN on {bc.pins.bkin} (port index, A = 0)"),
        ("BOARD_BKIN_PIN", f"{pin}u", f"TIM1 BKIN on {bc.pins.bkin}"),
    ]
    e = bc.enable
    pins += [
        ("BOARD_ENABLE_PORT", f"{e.port}u", f"operator enable input on {e.pin} (port index, A = 0)"),
        ("BOARD_ENABLE_PIN", f"{e.index}u", f"operator enable input on {e.pin}"),
        ("BOARD_ENABLE_ACTIVE_HIGH", f"{int(e.active_high)}u",
         "enable when " + ("high (pull-down: open = disabled)" if e.active_high else "low (pull-up: open = disabled)")),
    ]
    iwdg = [
        ("IWDG_PR_VALUE", f"{w.pr}u", f"LSI / {4 * 2 ** w.pr}"),
        ("IWDG_RLR_VALUE", f"{w.rlr}u", f"timeout {w.timeout_ms:.3f} ms at 32 kHz "
                                        f"({w.timeout_min_ms:.3f}..{w.timeout_max_ms:.3f} ms for LSI 47..17 kHz)"),
    ]
    ln = bc.link
    link = [
        ("LINK_USART_BASE", f"0x{ln.base:08X}u", f"{ln.name} (APB{ln.apb}, {ln.pclk_hz / 1e6:g} MHz)"),
        ("LINK_USART_IRQn", f"{ln.irq}u", f"{ln.name}'s interrupt"),
        ("LINK_IRQ_HANDLER", f"{ln.name}_IRQHandler", "its vector (startup.c)"),
        ("LINK_RCC_ENR", f"RCC_APB{ln.apb}ENR", f"{ln.name}'s clock enable register"),
        ("LINK_RCC_BIT", f"0x{1 << ln.rcc_bit:X}u", f"{ln.name}EN (bit {ln.rcc_bit})"),
        ("LINK_USART_BRR", f"{ln.brr}u", f"{ln.baud_actual:.0f} baud for {ln.baud:.0f} ({100 * ln.error:+.2f} %), "
                                          "16x oversampling"),
        ("LINK_AF", f"{ln.af}u", f"AF{ln.af}: {ln.name} on its pins"),
        ("LINK_TX_PORT", f"{ln.tx[1]}u", f"{ln.name}_TX on {ln.tx[0]} (port index, A = 0)"),
        ("LINK_TX_PIN", f"{ln.tx[2]}u", f"{ln.name}_TX on {ln.tx[0]}"),
        ("LINK_RX_PORT", f"{ln.rx[1]}u", f"{ln.name}_RX on {ln.rx[0]} (port index, A = 0)"),
        ("LINK_RX_PIN", f"{ln.rx[2]}u", f"{ln.name}_RX on {ln.rx[0]}"),
        ("LINK_DMA_BASE", f"0x{ln.dma_base:08X}u", f"DMA{ln.dma}: the receiver's bytes to memory"),
        ("LINK_DMA_STREAM", f"{ln.dma_stream}u", f"DMA{ln.dma} stream {ln.dma_stream} ({ln.name}_RX)"),
        ("LINK_DMA_CHANNEL", f"{ln.dma_channel}u", f"its channel ({ln.name}_RX)"),
        ("LINK_DMA_RCC_BIT", f"0x{1 << ln.dma_rcc_bit:X}u", f"RCC_AHB1ENR DMA{ln.dma}EN (bit {ln.dma_rcc_bit})"),
    ]
    return [
        ("version", [("BOARD_CONFIG_VERSION", f"{BOARD_CONFIG_VERSION}u",
                      "checked by the firmware (#error on mismatch)")]),
        ("clock tree", clock),
        ("TIM1: centre-aligned PWM, dead time, break, ADC trigger", tim),
        ("ADC1..3: triple injected simultaneous", adc),
        ("pins (TIM1 " + ",".join(PWM_SIGNALS) + " = " + " ".join(bc.pins.pwm) + ")", pins),
        ("independent watchdog", iwdg),
        (f"the operator link: {ln.name}, 8N1", link),
    ]


def render_board_config_h(cfg: Config, board: BoardConstants | None = None, **kwargs) -> str:
    """Render ``board_config.h`` for ``cfg`` (reproducible: no time stamps).

    ``board``: the board constants of ``cfg`` when the caller has them already
    (:class:`pll_codegen.design.Design` carries them); else they are derived here, and
    keyword arguments go to :func:`~pll_codegen.board.board_constants` (without them, the
    configuration's :class:`~pll_codegen.facts.Facts` hold them).
    """
    if board is not None:
        bc = board
    else:
        bc = board_constants(cfg, **kwargs) if kwargs else facts_for(cfg).board
    sections = _sections(bc)
    width = max(len(name) for _, defs in sections for name, _, _ in defs)
    return template_environment().get_template(TEMPLATE).render(
        banner=banner(TEMPLATE, cfg), sections=sections, width=width, vwidth=max(len(v) for _, defs in sections for _, v, _ in defs))
