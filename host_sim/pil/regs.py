"""The emulated STM32F407's address space and the registers the PIL gives a behaviour.

The memory map (flash, SRAM, CCM, the peripheral and private peripheral buses, the
system-memory page that holds the call trampolines) and the register model behind
``uc.mmio_map``: every word of the peripheral space reads what was last written,
with reset values and these behaviours (RM0090):

* ``RCC_CR``: HSERDY follows HSEON, PLLRDY follows PLLON; ``RCC_CFGR``: SWS follows SW;
* ``IWDG_SR`` reads 0 (updates done at once); a write of the reload key to
  ``IWDG_KR`` counts a watchdog reload;
* ``TIM1_SR`` and ``ADCx_SR``: status bits are rc_w0; ``TIM1_SR.BIF`` reads set while
  BKIN is held active, and ``TIM1_BDTR.MOE`` cannot be set then;
* ``DWT_CYCCNT`` reads the running cycle estimate (writable: an offset);
* ``DBGMCU_IDCODE`` is read-only: an STM32F407 of revision Z.
"""
from __future__ import annotations

from typing import Callable

__all__ = ["RegisterModel"]

FLASH_BASE, FLASH_SIZE = 0x0800_0000, 0x10_0000
SRAM_BASE, SRAM_SIZE = 0x2000_0000, 0x2_0000
CCM_BASE, CCM_SIZE = 0x1000_0000, 0x1_0000
PERIPH_BASE, PERIPH_SIZE = 0x4000_0000, 0x3_0000      # APB1, APB2, AHB1 (up to 0x4002_FFFF)
PPB_BASE, PPB_SIZE = 0xE000_0000, 0x10_0000           # ITM, DWT, SCS (NVIC, SCB), DBGMCU
TRAMP_BASE, TRAMP_SIZE = 0x1FFF_0000, 0x1000          # system memory: the return trampoline
STOP = TRAMP_BASE + 0x100                             # magic return address (nop; nop)

# registers the model gives a behaviour (RM0090; stm32f407_regs.h)
RCC_CR, RCC_PLLCFGR, RCC_CFGR = 0x4002_3800, 0x4002_3804, 0x4002_3808
FLASH_ACR = 0x4002_3C00
IWDG_KR, IWDG_SR = 0x4000_3000, 0x4000_300C
TIM1 = 0x4001_0000
TIM1_DIER, TIM1_SR, TIM1_CCR1, TIM1_BDTR = TIM1 + 0x0C, TIM1 + 0x10, TIM1 + 0x34, TIM1 + 0x44
ADC_BASES = (0x4001_2000, 0x4001_2100, 0x4001_2200)   # ADC1..3: phases a, b, c
ADC_SR_JEOC, ADC_SR_JSTRT = 1 << 2, 1 << 3
TIM_SR_BIF, TIM_DIER_BIE, TIM_BDTR_MOE = 1 << 7, 1 << 7, 1 << 15
DWT_CYCCNT = 0xE000_1004
DBGMCU_IDCODE = 0xE004_2000
#: DEV_ID 0x413 (STM32F405/407), REV_ID 0x1001 (revision Z: the firmware turns the prefetch on)
IDCODE_VALUE = 0x1001_6413
ADC_IRQ, BREAK_IRQ = 18, 24


class RegisterModel:
    """A register file behind ``uc.mmio_map``: words with reset values and behaviours.

    ``cycles_now`` gives the running cycle estimate that ``DWT_CYCCNT`` reads.
    """

    def __init__(self, cycles_now: Callable[[], int]):
        self.cycles_now = cycles_now
        self.reset()

    def reset(self) -> None:
        self.v: dict[int, int] = {RCC_CR: 0x0000_0083, RCC_PLLCFGR: 0x2400_3010, DBGMCU_IDCODE: IDCODE_VALUE}
        self.bkin = False
        self.iwdg_reloads = 0
        self.cyccnt_offset = 0

    def get(self, word: int) -> int:
        v = self.v.get(word, 0)
        if word == RCC_CR:                                  # HSERDY follows HSEON, PLLRDY follows PLLON
            v |= ((v >> 16) & 1) << 17 | ((v >> 24) & 1) << 25
        elif word == RCC_CFGR:                              # SWS follows SW
            v = (v & ~0xC) | ((v & 0x3) << 2)
        elif word == IWDG_SR:
            v = 0                                           # PVU/RVU: updates done at once
        elif word == TIM1_SR and self.bkin:
            v |= TIM_SR_BIF
        elif word == DWT_CYCCNT:
            v = (self.cycles_now() - self.cyccnt_offset) & 0xFFFF_FFFF
        return v

    def put(self, word: int, old: int, new: int, written: int, mask: int) -> int:
        if word == TIM1_SR or word in ADC_BASES:   # rc_w0 status bits
            new = old & (written | ~mask)
        if word == TIM1_BDTR and self.bkin:
            new &= ~TIM_BDTR_MOE                            # MOE cannot be set while BKIN is active
        elif word == IWDG_KR and (written & mask) == 0xAAAA:
            self.iwdg_reloads += 1
        elif word == DWT_CYCCNT:
            self.cyccnt_offset = (self.cycles_now() - new) & 0xFFFF_FFFF
        elif word == DBGMCU_IDCODE:
            new = old                                       # read-only
        return new & 0xFFFF_FFFF

    def read_cb(self, uc, offset, size, base):
        a = base + offset
        v = self.get(a & ~3)
        return (v >> (8 * (a & 3))) & ((1 << (8 * size)) - 1)

    def write_cb(self, uc, offset, size, value, base):
        a = base + offset
        w = a & ~3
        sh = 8 * (a & 3)
        mask = ((1 << (8 * size)) - 1) << sh
        old = self.v.get(w, 0)
        written = (value << sh) & mask
        self.v[w] = self.put(w, old, (old & ~mask) | written, written, mask)

