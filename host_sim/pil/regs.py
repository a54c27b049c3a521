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
* ``DBGMCU_IDCODE`` is read-only: an STM32F407 of revision Z;
* ``RCC_CSR``: the reset flags of the last resets (:meth:`RegisterModel.reset` sets them
  by cause and keeps the older ones, as the chip does), cleared by a write of RMVF;
* ``GPIOx_IDR``: the level of a pin driven from outside (:meth:`RegisterModel.drive`),
  else the level its pull in ``GPIOx_PUPDR`` gives (no pull: low);
* ``PWR_CR`` is writable only with ``RCC_APB1ENR.PWREN``; the backup SRAM (4 KiB at
  ``BKPSRAM_BASE``) reads 0 without ``RCC_AHB1ENR.BKPSRAMEN``, takes writes only with
  that clock and ``PWR_CR.DBP``, and keeps its contents through :meth:`RegisterModel.reset`
  (a reset of the MCU), not through :meth:`RegisterModel.power_on`;
* ``SCB_ICSR``: a write of PENDSVSET sets ``pendsv`` (the machine runs ``PendSV_Handler``
  after the control ISR and clears it); it reads back as PENDSVSET while pending;
* ``SCB_AIRCR``: a write of the key with SYSRESETREQ sets ``reset_requested`` and calls
  ``on_reset_request`` (the machine stops the emulation there);
* the operator link's USART, when :attr:`RegisterModel.uart` is set: the registers of
  :class:`host_sim.pil.uart.UartModel`.
"""
from __future__ import annotations

from typing import Callable

from pll_codegen.elf import STM32F407VG_REGIONS
from pll_codegen.reg_header import RegisterHeader

__all__ = ["RegisterModel", "ADDRESSES"]

# --- memory map: the chip's memories (pll_codegen.elf), the buses, the trampoline page --------
_MEM = {r.name: r for r in STM32F407VG_REGIONS}
FLASH_BASE, FLASH_SIZE = _MEM["flash"].origin, _MEM["flash"].length
SRAM_BASE, SRAM_SIZE = _MEM["sram"].origin, _MEM["sram"].length
CCM_BASE, CCM_SIZE = _MEM["ccm"].origin, _MEM["ccm"].length
PERIPH_BASE, PERIPH_SIZE = 0x4000_0000, 0x3_0000      # APB1, APB2, AHB1 (up to 0x4002_FFFF)
PPB_BASE, PPB_SIZE = 0xE000_0000, 0x10_0000           # ITM, DWT, SCS (NVIC, SCB), DBGMCU
TRAMP_BASE, TRAMP_SIZE = 0x1FFF_0000, 0x1000          # system memory: the return trampoline
STOP = TRAMP_BASE + 0x100                             # magic return address (nop; nop)

# --- the registers the model gives a behaviour: from the firmware's own stm32f407_regs.h ------
_H = RegisterHeader.load()
RCC_CR, RCC_PLLCFGR, RCC_CFGR = (_H.address(n) for n in ("RCC_CR", "RCC_PLLCFGR", "RCC_CFGR"))
FLASH_ACR = _H.address("FLASH_ACR")
FLASH_ACR_PRFTEN = _H.value("FLASH_ACR_PRFTEN")
IWDG_KR, IWDG_SR = _H.address("IWDG_KR"), _H.address("IWDG_SR")
TIM1 = _H.value("TIM1_BASE")
TIM1_DIER, TIM1_SR, TIM1_BDTR = (_H.address(n, base=TIM1) for n in ("TIM_DIER", "TIM_SR", "TIM_BDTR"))
TIM1_CCR = tuple(_H.address(f"TIM_CCR{k}", base=TIM1) for k in (1, 2, 3))
ADC_BASES = tuple(_H.value(f"ADC{k}_BASE") for k in (1, 2, 3))           # ADC1..3: phases a, b, c
ADC_SR = tuple(_H.address("ADC_SR", base=b) for b in ADC_BASES)
#: ADCx_JDR1..3: ranks 1 (converter current), 2 (grid current), 3 (PCC voltage) of ADC1..3
ADC_JDR = tuple(tuple(_H.address("ADC_JDR", base=b, n=n) for n in (1, 2, 3)) for b in ADC_BASES)
DWT_CYCCNT = _H.address("DWT_CYCCNT")
SCB_CPACR = _H.address("SCB_CPACR")
DBGMCU_IDCODE = _H.address("DBGMCU_IDCODE")
RCC_CSR, RCC_APB1ENR, RCC_AHB1ENR = (_H.address(n) for n in ("RCC_CSR", "RCC_APB1ENR", "RCC_AHB1ENR"))
PWR_CR, SCB_AIRCR = _H.address("PWR_CR"), _H.address("SCB_AIRCR")
SCB_ICSR, ICSR_PENDSVSET = _H.address("SCB_ICSR"), _H.value("SCB_ICSR_PENDSVSET")
BKPSRAM_BASE, BKPSRAM_SIZE = _H.value("BKPSRAM_BASE"), 0x1000
GPIO_BASES = tuple(_H.value("GPIOA_BASE") + 0x400 * k for k in range(5))  # ports A..E
GPIO_IDR = tuple(_H.address("GPIO_IDR", base=b) for b in GPIO_BASES)
GPIO_PUPDR = tuple(_H.address("GPIO_PUPDR", base=b) for b in GPIO_BASES)
#: ADC1_JDR4: rank 4 of ADC1, the DC link (ADC2/3: their rank 3 again)
ADC_JDR4 = tuple(_H.address("ADC_JDR", base=b, n=4) for b in ADC_BASES)
RCC_CSR_RMVF = _H.value("RCC_CSR_RMVF")
CSR_FLAGS = {name: _H.value(f"RCC_CSR_{name}") for name in ("BORRSTF", "PINRSTF", "PORRSTF", "SFTRSTF",
                                                              "IWDGRSTF", "WWDGRSTF")}
#: reset cause -> the RCC_CSR flags it sets (every internal source also pulls NRST: PINRSTF)
RESET_FLAGS = {
    "power": CSR_FLAGS["PORRSTF"] | CSR_FLAGS["BORRSTF"] | CSR_FLAGS["PINRSTF"],
    "pin": CSR_FLAGS["PINRSTF"],
    "iwdg": CSR_FLAGS["IWDGRSTF"] | CSR_FLAGS["PINRSTF"],
    "software": CSR_FLAGS["SFTRSTF"] | CSR_FLAGS["PINRSTF"],
}
RCC_APB1ENR_PWREN, RCC_AHB1ENR_BKPSRAMEN = _H.value("RCC_APB1ENR_PWREN"), _H.value("RCC_AHB1ENR_BKPSRAMEN")
PWR_CR_DBP = _H.value("PWR_CR_DBP")
AIRCR_KEY, AIRCR_SYSRESETREQ = _H.value("SCB_AIRCR_VECTKEY"), _H.value("SCB_AIRCR_SYSRESETREQ")
GPIO_PUPD_UP, GPIO_PUPD_DOWN = _H.value("GPIO_PUPD_UP"), _H.value("GPIO_PUPD_DOWN")

ADC_SR_JEOC, ADC_SR_JSTRT = _H.value("ADC_SR_JEOC"), _H.value("ADC_SR_JSTRT")
TIM_SR_BIF, TIM_DIER_BIE, TIM_BDTR_MOE = _H.value("TIM_SR_BIF"), _H.value("TIM_DIER_BIE"), _H.value("TIM_BDTR_MOE")
RCC_CR_HSEON, RCC_CR_HSERDY = _H.value("RCC_CR_HSEON"), _H.value("RCC_CR_HSERDY")
RCC_CR_PLLON, RCC_CR_PLLRDY = _H.value("RCC_CR_PLLON"), _H.value("RCC_CR_PLLRDY")
RCC_CFGR_SW_MASK, RCC_CFGR_SWS_MASK = _H.value("RCC_CFGR_SW_MASK"), _H.value("RCC_CFGR_SWS_MASK")
RCC_CFGR_SW_SHIFT, RCC_CFGR_SWS_SHIFT = _H.value("RCC_CFGR_SW_SHIFT"), _H.value("RCC_CFGR_SWS_SHIFT")
IWDG_KR_KEY_RELOAD = _H.value("IWDG_KR_KEY_RELOAD")
ADC_IRQ, BREAK_IRQ = _H.value("ADC_IRQn"), _H.value("TIM1_BRK_TIM9_IRQn")
#: REV_ID of revision Z (the default; the firmware turns the prefetch on on every revision but A) and the low half as
#: the chip reads it: DEV_ID 0x413 (STM32F405/407) in bits 11:0, the reserved bits 15:12 = 6
IDCODE_VALUE = _H.value("DBGMCU_IDCODE_REV_ID_Z") | 0x6413
#: reset values (RM0090 7.3.1, 7.3.2): HSION, HSIRDY, HSITRIM = 16; PLLCFGR's documented reset
RCC_CR_RESET, RCC_PLLCFGR_RESET = 0x0000_0083, 0x2400_3010

#: every register address above by name (``tests/test_svd.py`` checks each against the SVD)
ADDRESSES: dict[str, int] = {
    "RCC_CR": RCC_CR, "RCC_PLLCFGR": RCC_PLLCFGR, "RCC_CFGR": RCC_CFGR, "FLASH_ACR": FLASH_ACR,
    "IWDG_KR": IWDG_KR, "IWDG_SR": IWDG_SR, "TIM1_DIER": TIM1_DIER, "TIM1_SR": TIM1_SR, "TIM1_BDTR": TIM1_BDTR,
    **{f"TIM1_CCR{k + 1}": a for k, a in enumerate(TIM1_CCR)},
    **{f"ADC{k + 1}_SR": a for k, a in enumerate(ADC_SR)},
    **{f"ADC{k + 1}_JDR{n + 1}": a for k, row in enumerate(ADC_JDR) for n, a in enumerate(row)},
    "DWT_CYCCNT": DWT_CYCCNT, "SCB_CPACR": SCB_CPACR, "SCB_ICSR": SCB_ICSR, "DBGMCU_IDCODE": DBGMCU_IDCODE,
    "RCC_CSR": RCC_CSR, "RCC_APB1ENR": RCC_APB1ENR, "RCC_AHB1ENR": RCC_AHB1ENR, "PWR_CR": PWR_CR,
    **{f"GPIO{'ABCDE'[k]}_IDR": a for k, a in enumerate(GPIO_IDR)},
    **{f"GPIO{'ABCDE'[k]}_PUPDR": a for k, a in enumerate(GPIO_PUPDR)},
    **{f"ADC{k + 1}_JDR4": a for k, a in enumerate(ADC_JDR4)},
}
del _H


class RegisterModel:
    """A register file behind ``uc.mmio_map``: words with reset values and behaviours.

    ``cycles_now`` gives the running cycle estimate that ``DWT_CYCCNT`` reads.
    """

    def __init__(self, cycles_now: Callable[[], int], rev_id: int | None = None):
        self.cycles_now = cycles_now
        #: DBGMCU_IDCODE: revision Z unless ``rev_id`` (REV_ID, e.g. 0x1000 for revision A) is given
        self.idcode = IDCODE_VALUE if rev_id is None else (rev_id << 16) | (IDCODE_VALUE & 0xFFFF)
        self.on_reset_request: Callable[[], None] | None = None
        #: the operator link's USART (host_sim.pil.uart.UartModel), when the machine has one
        self.uart = None
        self.power_on()

    def power_on(self) -> None:
        """Power-up: the backup SRAM is lost (no VBAT), RCC_CSR holds POR, BOR, PIN."""
        self.bkpsram: dict[int, int] = {}
        self.csr_flags = 0
        self.reset("power")

    def reset(self, cause: str = "pin") -> None:
        """A reset of the MCU (``cause``: "power", "pin", "iwdg", "software"): every register
        to its reset value but the backup SRAM and the reset flags (which add up)."""
        if cause not in RESET_FLAGS:
            raise ValueError(f"reset cause must be one of {sorted(RESET_FLAGS)}, not {cause!r}")
        self.csr_flags |= RESET_FLAGS[cause]
        self.v: dict[int, int] = {RCC_CR: RCC_CR_RESET, RCC_PLLCFGR: RCC_PLLCFGR_RESET, DBGMCU_IDCODE: self.idcode}
        self.bkin = False
        self.pendsv = False
        self.iwdg_reloads = 0
        self.cyccnt_offset = 0
        if getattr(self, "uart", None) is not None:
            self.uart.reset()
        self.reset_requested = False
        #: (port, pin) -> level driven from outside (absent: the pull decides)
        self.driven: dict[tuple[int, int], bool] = {}

    def drive(self, port: int, pin: int, level: bool | None) -> None:
        """Drive a GPIO input from outside (None: release it to its pull)."""
        if level is None:
            self.driven.pop((port, pin), None)
        else:
            self.driven[(port, pin)] = bool(level)

    def _idr(self, port: int) -> int:
        pupdr = self.v.get(GPIO_PUPDR[port], 0)
        v = 0
        for n in range(16):
            lvl = self.driven.get((port, n))
            if lvl is None:
                lvl = (pupdr >> (2 * n)) & 3 == GPIO_PUPD_UP
            v |= int(lvl) << n
        return v

    def _bkp_clock(self) -> bool:
        return bool(self.v.get(RCC_AHB1ENR, 0) & RCC_AHB1ENR_BKPSRAMEN)

    def bkp_word(self, offset: int) -> int:
        """A word of the backup SRAM (whatever the clocks), for the tests."""
        return self.bkpsram.get(BKPSRAM_BASE + offset, 0)

    def get(self, word: int) -> int:
        if self.uart is not None and self.uart.covers(word):
            return self.uart.get(word)
        if BKPSRAM_BASE <= word < BKPSRAM_BASE + BKPSRAM_SIZE:
            return self.bkpsram.get(word, 0) if self._bkp_clock() else 0
        v = self.v.get(word, 0)
        if word in GPIO_IDR:
            return self._idr(GPIO_IDR.index(word))
        if word == RCC_CSR:
            return (v & 0x00FF_FFFF) | self.csr_flags
        if word == RCC_CR:                                  # HSERDY follows HSEON, PLLRDY follows PLLON
            v |= (RCC_CR_HSERDY if v & RCC_CR_HSEON else 0) | (RCC_CR_PLLRDY if v & RCC_CR_PLLON else 0)
        elif word == RCC_CFGR:                              # SWS follows SW
            sw = (v & RCC_CFGR_SW_MASK) >> RCC_CFGR_SW_SHIFT
            v = (v & ~RCC_CFGR_SWS_MASK) | (sw << RCC_CFGR_SWS_SHIFT)
        elif word == IWDG_SR:
            v = 0                                           # PVU/RVU: updates done at once
        elif word == TIM1_SR and self.bkin:
            v |= TIM_SR_BIF
        elif word == DWT_CYCCNT:
            v = (self.cycles_now() - self.cyccnt_offset) & 0xFFFF_FFFF
        elif word == SCB_ICSR:
            v = ICSR_PENDSVSET if self.pendsv else 0        # PENDSVSET reads the pending state
        return v

    def put(self, word: int, old: int, new: int, written: int, mask: int) -> int:
        if word == TIM1_SR or word in ADC_SR:      # rc_w0 status bits
            new = old & (written | ~mask)
        if word == TIM1_BDTR and self.bkin:
            new &= ~TIM_BDTR_MOE                            # MOE cannot be set while BKIN is active
        elif word == IWDG_KR and (written & mask) == IWDG_KR_KEY_RELOAD:
            self.iwdg_reloads += 1
        elif word == DWT_CYCCNT:
            self.cyccnt_offset = (self.cycles_now() - new) & 0xFFFF_FFFF
        elif word == DBGMCU_IDCODE or word in GPIO_IDR:
            new = old                                       # read-only
        elif word == RCC_CSR:
            if new & RCC_CSR_RMVF:
                self.csr_flags = 0                          # RMVF: the reset flags cleared
            new &= 0x00FF_FFFF & ~RCC_CSR_RMVF
        elif word == PWR_CR and not self.v.get(RCC_APB1ENR, 0) & RCC_APB1ENR_PWREN:
            new = old                                       # no PWR clock: the write is lost
        elif word == SCB_ICSR:
            if written & ICSR_PENDSVSET:
                self.pendsv = True                          # PendSV pending (the machine runs it)
            new = 0
        elif word == SCB_AIRCR:
            if (written & mask) >> 16 == AIRCR_KEY >> 16 and written & AIRCR_SYSRESETREQ:
                self.reset_requested = True
                if self.on_reset_request is not None:
                    self.on_reset_request()
            new = 0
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
        if self.uart is not None and self.uart.covers(w):
            self.uart.put(w, (value << sh) & mask)
            return
        if BKPSRAM_BASE <= w < BKPSRAM_BASE + BKPSRAM_SIZE:   # backup SRAM: clock and DBP needed
            if self._bkp_clock() and self.v.get(PWR_CR, 0) & PWR_CR_DBP:
                old = self.bkpsram.get(w, 0)
                self.bkpsram[w] = (old & ~mask) | ((value << sh) & mask)
            return
        old = self.v.get(w, 0)
        written = (value << sh) & mask
        self.v[w] = self.put(w, old, (old & ~mask) | written, written, mask)

