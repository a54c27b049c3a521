"""The emulated machine and its runner: :class:`PilStep` (see :mod:`host_sim.pil`).

The firmware image is loaded into unicorn (Thumb, M-class, Cortex-M4) with the memory
map and register model of :mod:`host_sim.pil.regs`; ``ctrl_step`` is called through a
trampoline (step level) or the firmware boots from its reset vector and its ADC
interrupt handler runs once per sample (ISR level). Costs come from the block hook
(:mod:`host_sim.pil.hook`, or a Python hook) over the cycle table of
:mod:`host_sim.pil.cycles`.
"""
from __future__ import annotations

import bisect
import re
from array import array
from collections import Counter
from pathlib import Path

from pll_codegen.config import Config
from pll_codegen.elf import load_image
from pll_codegen.emit import STATE_FIELDS
from pll_codegen.fixed_model import FixedOutput

from .common import F_CPU_HZ, PilError
from .cycles import CycleModel, cycle_table
from .hook import native as native_hook
from .layout import _IN, _OUT, CTRL_IN_BREAK, CTRL_IN_ENABLE, CTRL_IN_RESET, check_layout
from .regs import (ADC_IRQ, ADC_JDR, ADC_JDR4, ADC_SR, ADC_SR_JEOC, ADC_SR_JSTRT, BREAK_IRQ,
                   CCM_BASE, CCM_SIZE, RCC_CSR,
                   FLASH_ACR, FLASH_ACR_PRFTEN, FLASH_BASE, FLASH_SIZE, PERIPH_BASE, PERIPH_SIZE, PPB_BASE, PPB_SIZE, SCB_CPACR,
                   SRAM_BASE, SRAM_SIZE, STOP, TIM1_BDTR, TIM1_CCR, TIM1_DIER, TIM1_SR, TIM_BDTR_MOE, TIM_DIER_BIE,
                   TIM_SR_BIF, TRAMP_BASE, TRAMP_SIZE, RegisterModel)

__all__ = ["PilStep", "make_pil_adapter", "pil_cost_summary"]


class PilStep:
    """The firmware's controller on an emulated Cortex-M4 behind :class:`host_sim.sil.CStep`'s
    interface.

    Parameters
    ----------
    cfg : Config
        The configuration; its firmware is built (or reused) by ``build_firmware``.
    level : {"step", "isr"}
        Call ``ctrl_step`` directly, or boot the firmware and run its ADC interrupt handler.
    count : bool
        Record instruction and cycle counts (a block hook).
    native : bool or None
        Count with the compiled block hook (fast); False: a Python hook (slow, the
        reference the native one is tested against); None: native when it builds.
    measure_stack : bool
        Paint the stack before each invocation and record the deepest word written.
    flash_stats : bool
        Also count the flash data reads (a memory-read hook on flash: literal pools,
        constant tables) for the cold-cache bound; code lines are always counted.
    elf : path, optional
        Use this ELF instead of building one for ``cfg``.
    rev_id : int, optional
        The silicon revision the emulated DBGMCU_IDCODE reports (REV_ID: 0x1000 = A,
        0x1001 = Z, ...); revision Z by default.

    Operator inputs at the ISR level: ``FLAG_ENABLE`` (4) in ``flags`` drives the enable
    pin (``board.enable_pin``) to its active level for the sample, without it the pin is
    released to its pull (the firmware's, read back from GPIOx_PUPDR); ``FLAG_RESET`` is
    the fault acknowledge (``fw_reset_request``); ``FLAG_BREAK`` is BKIN. ``vdc``: the
    DC-link ADC code of the sample (None: ``VDC_NOM_CODE``, the code of converter.vdc_v).

    After every ISR-level step, :attr:`period` tells what TIM1 did in that PWM period:
    ``active_ccr`` (the compare values the update at its start loaded: the previous ISR's),
    ``moe_before`` / ``moe_after`` (MOE before and after the ISR), ``isr_end_cycles``
    (cycles from the update to the end of the ISR: the conversions and the ISR) and
    ``preload`` (the CCRs written, active from the next update).
    """

    MAX_INSNS = 1_000_000        # per invocation: a runaway stops the emulation

    def __init__(self, cfg: Config | None, level: str = "step", count: bool = True, native: bool | None = None,
                 measure_stack: bool = True, flash_stats: bool = False, elf: str | Path | None = None,
                 model: CycleModel | None = None, rev_id: int | None = None, link: bool = False):
        import cffi
        import unicorn
        from unicorn import arm_const as A

        from host_sim.sil import CDEF
        if level not in ("step", "isr"):
            raise ValueError(f"level must be 'step' or 'isr', not {level!r}")
        if link and level != "isr":
            raise ValueError("link=True needs level='isr' (the main loop and the USART interrupt)")
        self.level = level
        self.link = bool(link)
        self.rev_id = rev_id
        if elf is None:
            from pll_codegen.firmware_build import build_firmware
            elf = build_firmware(cfg).elf
        self.elf = Path(elf)
        self.img = load_image(self.elf)
        self.model = model or CycleModel()
        self.insns = cycle_table(self.img, self.model)
        if cfg is not None:
            self.f_pwm_hz = 1.0 / cfg.ts_s
        else:
            self.f_pwm_hz = 30e3
        #: periods per run of the observer task (its deadline), None without a configuration
        self.obs_n = cfg.ls.decimation if cfg is not None else None
        self._board_of(cfg)
        self.uart = None
        self.ffi = cffi.FFI()
        self.ffi.cdef(CDEF)
        check_layout(self.ffi, self.img)
        self._obs_off = self.ffi.offsetof("ctrl_output_t", "observe")
        self._U, self._A = unicorn, A
        self.count = count
        self.measure_stack = measure_stack
        self.flash_stats = flash_stats
        self.native = None
        self._native_required = bool(native)
        if count and native is not False:
            try:
                self.native = native_hook()
            except Exception as e:  # noqa: BLE001 - no host compiler: the Python hook
                if native:
                    raise PilError(f"native block hook: {e}") from e
        self._binfo: dict[int, tuple] = {}
        self.block_hits: Counter = Counter()
        self.taken_hits: Counter = Counter()
        self._make_machine()
        self._clear_stats()
        self.reset()

    def _board_of(self, cfg: Config | None) -> None:
        """The enable pin and the nominal Vdc code of ``cfg`` (None: the default configuration)."""
        from pll_codegen.board import board_constants
        from pll_codegen.quantise import params_for
        c = cfg if cfg is not None else Config()
        e = board_constants(c).enable
        self.enable_port, self.enable_pin, self.enable_active_high = e.port, e.index, e.active_high
        self.vdc_nom = params_for(c).k("VDC_NOM_CODE")
        self.link_uart = board_constants(c).link
        from pll_codegen.board import adc_layout, clock_tree
        self.adc_seq_cycles = int(round(adc_layout(c, clock_tree(c.board.hse_hz, c.board.sysclk_hz)).seq_ns
                                        * 1e-9 * F_CPU_HZ))

    # --- the machine --------------------------------------------------------------------
    def _make_machine(self) -> None:
        U, A = self._U, self._A
        uc = U.Uc(U.UC_ARCH_ARM, U.UC_MODE_THUMB | U.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        for base, size in ((FLASH_BASE, FLASH_SIZE), (SRAM_BASE, SRAM_SIZE), (CCM_BASE, CCM_SIZE),
                           (TRAMP_BASE, TRAMP_SIZE)):
            uc.mem_map(base, size)
        self.regs = RegisterModel(self._cycles_now, self.rev_id)
        self.regs.on_reset_request = uc.emu_stop            # SYSRESETREQ: the core stops there
        if self.link:
            from .uart import UartModel
            ln = self.link_uart
            self.uart = UartModel(ln.base, 10.0 * F_CPU_HZ / ln.baud_actual)
            self.regs.uart = self.uart
            self.uart.attach_dma(self.regs, ln.dma_base + 0x10 + 0x18 * ln.dma_stream,
                                 lambda a, b: uc.mem_write(a, bytes([b])))
        for base, size in ((PERIPH_BASE, PERIPH_SIZE), (PPB_BASE, PPB_SIZE)):
            uc.mmio_map(base, size, self.regs.read_cb, base, self.regs.write_cb, base)
        uc.mem_write(STOP, b"\x00\xbf\x00\xbf")                  # nop; nop
        self.uc = uc
        self._blocks: list[int] = []
        self._data_reads: list[int] = []
        if self.count and self.native is not None:
            try:
                self._install_native()
            except Exception as e:  # noqa: BLE001 - another unicorn binding: the Python hook
                if self._native_required:
                    raise PilError(f"native block hook: {e}") from e
                self.native = None
        if self.count and self.native is None:
            append = self._blocks.append

            def hook(_uc, addr, size, _ud):
                append(addr << 16 | size)
            uc.hook_add(U.UC_HOOK_BLOCK, hook, begin=FLASH_BASE, end=FLASH_BASE + FLASH_SIZE - 1)
            if self.flash_stats:
                dr = self._data_reads.append

                def rhook(_uc, _access, addr, _size, _value, _ud):
                    dr(addr)
                uc.hook_add(U.UC_HOOK_MEM_READ, rhook, begin=FLASH_BASE, end=FLASH_BASE + FLASH_SIZE - 1)
        if self.level == "step":
            ends = [s.vma + s.size for s in self.img.sections
                    if s.size and SRAM_BASE <= s.vma < SRAM_BASE + SRAM_SIZE and s.name != ".stack_reserve"]
            base = (max(ends, default=SRAM_BASE) + 63) & ~63
            self.p_state = base
            self.p_in = (self.p_state + self.ffi.sizeof("ctrl_state_t") + 7) & ~7
            self.p_out = (self.p_in + self.ffi.sizeof("ctrl_input_t") + 7) & ~7
            self.sp0 = SRAM_BASE + SRAM_SIZE
        else:
            self.p_state = self._addr("ctrl_state")
            self.p_out = self._addr("fw_ctrl_out")
        self.f_step = self._addr("ctrl_step")
        self.f_init = self._addr("ctrl_init")

    def _addr(self, name: str) -> int:
        try:
            return self.img.addr(name)
        except KeyError:
            raise PilError(f"{self.elf.name}: no symbol {name!r}") from None

    def _function_at(self, addr: int) -> str | None:
        f = self.img.function_at(addr)
        return f.name if f is not None else None

    def _install_native(self) -> None:
        """Tables over the code and the compiled block hook (see ``pil_hook.c``)."""
        import ctypes

        from unicorn.unicorn_py3.unicorn import uclib
        ffi, lib = self.native
        ins = self.insns
        lo = min(a for a in ins if FLASH_BASE <= a < FLASH_BASE + FLASH_SIZE)
        hi = max(a + i.size for a, i in ins.items() if FLASH_BASE <= a < FLASH_BASE + FLASH_SIZE)
        nh = (hi - lo) // 2
        cum_n = ffi.new("uint32_t[]", nh + 1)
        cum_c = ffi.new("uint32_t[]", nh + 1)
        cum_d = ffi.new("uint32_t[]", nh + 1)
        corr = ffi.new("int32_t[]", nh + 1)
        last = ffi.new("int32_t[]", [-1] * (nh + 1))
        kind = ffi.new("uint8_t[]", nh + 1)
        n = c = d = 0
        prev = None
        for h in range(nh):
            a = lo + 2 * h
            cum_n[h], cum_c[h], cum_d[h] = n, c, d
            i = ins.get(a)
            if i is None:
                continue
            static = i.cycles
            if (i.load and prev is not None and prev.addr + prev.size == a and (prev.load or prev.store)
                    and prev.dest != i.addr_reg):
                static = self.model.load_pipelined_cycles
            corr[h] = i.cycles - static                    # a block's first instruction: not pipelined
            n += 1
            c += static
            d += i.div
            e = h + i.size // 2
            last[e] = h
            kind[h] = {None: 0, "u": 1, "c": 2}[i.branch]
            prev = i
        cum_n[nh], cum_c[nh], cum_d[nh] = n, c, d
        nlines = FLASH_SIZE // 16
        a = ffi.new("pil_acct_t *")
        keep = dict(cum_n=cum_n, cum_c=cum_c, cum_d=cum_d, corr=corr, last=last, kind=kind,
                    diff=ffi.new("int64_t[]", nh + 1), taken=ffi.new("uint64_t[]", nh + 1),
                    imark=ffi.new("uint32_t[]", nlines), dmark=ffi.new("uint32_t[]", nlines),
                    where=ffi.new("int32_t[]", nlines))
        a.base, a.nhalf = lo, nh
        a.cum_n, a.cum_c, a.cum_div, a.corr, a.last_start, a.kind = cum_n, cum_c, cum_d, corr, last, kind
        a.diff, a.taken_hits, a.imark, a.dmark = keep["diff"], keep["taken"], keep["imark"], keep["dmark"]
        a.flash_base, a.nlines = FLASH_BASE, nlines
        a.where = keep["where"]
        self._acct, self._acct_keep, self._code_lo, self._code_nh = a, keep, lo, nh
        U = self._U
        add = ctypes.cast(uclib.uc_hook_add, ctypes.c_void_p).value
        err = lib.pil_install(add, self.uc._uch.value, a, U.UC_HOOK_BLOCK, U.UC_HOOK_MEM_READ,
                              FLASH_BASE, FLASH_BASE + FLASH_SIZE - 1, 1 if self.flash_stats else 0)
        if err:
            raise PilError(f"uc_hook_add failed: error {err}")

    def _trampoline(self, slot: int, target: int, args=(0, 0, 0)) -> tuple[int, int]:
        """Write a call stub in the system-memory page: ``ldr r0-r2, =args; ldr r3, =target;
        blx r3`` and the return point; returns (entry, return address). Calling through it
        needs no register writes per invocation (the callee restores SP)."""
        base = TRAMP_BASE + 0x200 + 0x40 * slot
        code = bytearray()
        lits = [*args[:3], *(0,) * (3 - len(args[:3])), target | 1]
        lit0 = base + 12
        for rd in range(4):
            a = base + 2 * rd
            imm = (lit0 + 4 * rd - ((a + 4) & ~3)) // 4
            code += (0x4800 | rd << 8 | imm).to_bytes(2, "little")      # ldr rd, [pc, #imm*4]
        code += (0x4798).to_bytes(2, "little")                          # blx r3
        code += (0xBF00).to_bytes(2, "little")                          # return point: nop
        for v in lits:
            code += (v & 0xFFFF_FFFF).to_bytes(4, "little")
        self.uc.mem_write(base, bytes(code))
        return base, base + 10

    def _call(self, stub: tuple[int, int]) -> None:
        """Run a stub of :meth:`_trampoline` to its return (SP already set)."""
        try:
            self.uc.emu_start(stub[0] | 1, stub[1], count=self.MAX_INSNS)
        except self._U.UcError as e:
            pc = self.uc.reg_read(self._A.UC_ARM_REG_PC)
            raise PilError(f"emulation fault at pc={pc:#010x} ({self._function_at(pc)}): {e}") from None
        pc = self.uc.reg_read(self._A.UC_ARM_REG_PC)
        if pc != stub[1]:
            raise PilError(f"did not return: stopped at pc={pc:#010x} ({self._function_at(pc)}), "
                           f"limit {self.MAX_INSNS} instructions")
        if self.native is not None and self._acct.bad:
            raise PilError(f"executed code outside the disassembled image at {self._acct.bad_addr:#010x}")

    def _enable_fpu(self) -> None:
        A = self._A
        self.uc.reg_write(A.UC_ARM_REG_C1_C0_2, 0xF << 20)      # CPACR: CP10, CP11 full access
        self.uc.reg_write(A.UC_ARM_REG_FPEXC, 1 << 30)          # FPEXC.EN
        self.regs.v[SCB_CPACR] = 0xF << 20                      # and its memory-mapped copy

    def _load(self, cause: str | None = None) -> None:
        """RAM cleared, the image loaded, the registers reset (``cause`` None: power-on, the
        backup SRAM lost; else a reset of that cause, the backup SRAM kept)."""
        uc = self.uc
        if self.native is not None:                     # caches empty after a reset
            a, ffi = self._acct, self.native[0]
            w = self._acct_keep["where"]
            ffi.memmove(w, b"\xff" * ffi.sizeof(w), ffi.sizeof(w))
            for k in range(64):
                a.inode_line[k] = 0xFFFF_FFFF
                a.inode_prev[k] = k - 1
                a.inode_next[k] = k + 1 if k < 63 else -1
            a.ihead, a.itail = 0, 63
            for k in range(8):
                a.dtag[k] = 0
                a.dage[k] = 0
            a.tick, a.last_line = 0, -2
        for base, size in ((SRAM_BASE, SRAM_SIZE), (CCM_BASE, CCM_SIZE)):
            uc.mem_write(base, bytes(size))
        for addr, data in self.img.loads:
            uc.mem_write(addr, data)                            # flash images and .data initial values
        if cause is None:
            self.regs.power_on()
        else:
            self.regs.reset(cause)
        self._enable_fpu()

    def _run(self, entry: int, sp: int, args=(), until: int = STOP, lr: int = STOP | 1) -> None:
        A, uc = self._A, self.uc
        for r, v in zip((A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3), args):
            uc.reg_write(r, v & 0xFFFF_FFFF)
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, lr)
        try:
            uc.emu_start(entry | 1, until, count=self.MAX_INSNS)
        except self._U.UcError as e:
            pc = uc.reg_read(A.UC_ARM_REG_PC)
            raise PilError(f"emulation fault at pc={pc:#010x} ({self._function_at(pc)}): {e}") from None
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        if pc != until:
            raise PilError(f"did not return: stopped at pc={pc:#010x} ({self._function_at(pc)}), "
                           f"limit {self.MAX_INSNS} instructions")
        if self.native is not None and self._acct.bad:
            raise PilError(f"executed code outside the disassembled image at {self._acct.bad_addr:#010x}")

    # --- cost accounting ------------------------------------------------------------------
    def _block_info(self, key: int) -> tuple:
        """Python accounting: (instructions, cycles, branch kind, fall-through, divisions,
        last instruction, first line, last line) of the block ``key`` = addr << 16 | size."""
        addr, size = key >> 16, key & 0xFFFF
        end = addr + size
        insns = self.insns
        n = cyc = ndiv = 0
        prev = last = None
        a = addr
        while a < end:
            ins = insns.get(a)
            if ins is None:
                raise PilError(f"no instruction at {a:#010x} (executing data?)")
            c = ins.cycles
            if ins.load and prev is not None and (prev.load or prev.store) and prev.dest != ins.addr_reg:
                c = self.model.load_pipelined_cycles
            n += 1
            cyc += c
            ndiv += ins.div
            prev = last = ins
            a += ins.size
        info = (n, cyc, last.branch, end, ndiv, last.addr)
        self._binfo[key] = info
        return info

    def _begin(self) -> None:
        if self.native is not None:
            self.native[1].pil_begin(self._acct)
            return
        self._blocks.clear()
        self._acc = [0, 0, 0, 0]            # instructions, base cycles, taken branches, divisions
        self._acc_i = 0
        self._pend = None                   # (kind, fall-through, branch address) of the last block
        self._data_reads.clear()

    def _account(self) -> None:
        """Python accounting: fold the blocks recorded since the last call into the counts."""
        blocks = self._blocks
        i0, i1 = self._acc_i, len(blocks)
        if i0 == i1:
            return
        binfo = self._binfo
        hits = self.block_hits
        n, cyc, taken, ndiv = self._acc
        pend = self._pend
        for k in blocks[i0:i1]:
            info = binfo.get(k) or self._block_info(k)
            if pend is not None and (pend[0] == "u" or (k >> 16) != pend[1]):
                taken += 1
                self.taken_hits[pend[2]] += 1
            n += info[0]
            cyc += info[1]
            ndiv += info[4]
            pend = (info[2], info[3], info[5]) if info[2] else None
            hits[k] += 1
        self._acc = [n, cyc, taken, ndiv]
        self._acc_i = i1
        self._pend = pend

    def _cycles_now(self) -> int:
        """Running cycle estimate (for DWT_CYCCNT): finished invocations plus this one so far."""
        if not self.count:                  # no counts: time advances 8 cycles per read
            self._total_cycles += 8
            return self._total_cycles
        if self.native is not None:
            a = self._acct
            return self._total_cycles + a.cyc + a.taken * self.model.branch_refill
        self._account()
        _, cyc, taken, _ = self._acc
        return self._total_cycles + cyc + taken * self.model.branch_refill

    def _end(self, extra_cycles: int = 0) -> tuple:
        """Close an invocation: (instructions, base cycles, taken, divisions, code lines,
        data lines, data reads)."""
        if not self.count:
            return (0,) * 10
        if self.native is not None:
            a = self._acct
            self.native[1].pil_end(a)
            res = (a.n, a.cyc + extra_cycles, a.taken, a.ndiv, a.ilines, a.dlines, a.dreads, a.imiss,
                   a.imiss_jump, a.dmiss)
        else:
            self._account()
            if self._pend is not None:           # the return (bx lr / pop {pc}) to the trampoline
                self._acc[2] += 1
                self.taken_hits[self._pend[2]] += 1
                self._pend = None
            n, cyc, taken, ndiv = self._acc
            lines = set()
            for k in set(self._blocks):
                ad, sz = k >> 16, k & 0xFFFF
                lines.update(range((ad - FLASH_BASE) >> 4, ((ad + sz - 1 - FLASH_BASE) >> 4) + 1))
            dl = {(x - FLASH_BASE) >> 4 for x in self._data_reads}
            res = (n, cyc + extra_cycles, taken, ndiv, len(lines), len(dl), len(self._data_reads), 0, 0, 0)
        self._total_cycles += res[1] + res[2] * self.model.branch_refill
        return res

    def _record(self, res) -> None:
        for arr, v in zip(self._series, res):
            arr.append(v)

    def _record_task(self, res) -> None:
        """Record one run of the observer task (its costs apart from the control ISR's)."""
        for arr, v in zip(self._tseries, res):
            arr.append(v)

    def _clear_stats(self) -> None:
        self._series = tuple(array("q") for _ in range(10))
        (self.s_insns, self.s_base, self.s_taken, self.s_div, self.s_ilines, self.s_dlines,
         self.s_dreads, self.s_imiss, self.s_imiss_jump, self.s_dmiss) = self._series
        self.s_stack = array("q")
        #: the observer task's runs: instructions, base cycles, taken, ..., as _series
        self._tseries = tuple(array("q") for _ in range(10))
        self.block_hits.clear()
        self.taken_hits.clear()
        if self.native is not None and hasattr(self, "_acct"):
            ffi = self.native[0]
            for k in ("diff", "taken"):
                buf = self._acct_keep[k]
                ffi.memmove(buf, bytes(ffi.sizeof(buf)), ffi.sizeof(buf))
        self._total_cycles = 0

    def clear_costs(self) -> None:
        """Forget the recorded costs (the controller state is kept)."""
        self._clear_stats()

    def _exec_counts(self) -> tuple[dict[int, int], dict[int, int]]:
        """Executed instructions and taken branches per address since the last clear."""
        if self.native is not None:
            import numpy as np
            ffi = self.native[0]
            nh = self._code_nh
            diff = np.frombuffer(ffi.buffer(self._acct_keep["diff"]), dtype=np.int64)
            cnt = np.cumsum(diff)[:nh]
            tk = np.frombuffer(ffi.buffer(self._acct_keep["taken"]), dtype=np.uint64)
            lo = self._code_lo
            execd = {lo + 2 * int(h): int(cnt[h]) for h in np.nonzero(cnt)[0] if lo + 2 * int(h) in self.insns}
            taken = {lo + 2 * int(h): int(tk[h]) for h in np.nonzero(tk)[0]}
            return execd, taken
        execd: Counter = Counter()
        for key, h in self.block_hits.items():
            a, end = key >> 16, (key >> 16) + (key & 0xFFFF)
            while a < end:
                execd[a] += h
                a += self.insns[a].size
        return dict(execd), dict(self.taken_hits)

    # --- stack --------------------------------------------------------------------------
    _PAINT = 0xC5C5C5C5
    _PAINT_BYTES = 1024

    def _paint(self, sp: int) -> None:
        if self.measure_stack:
            self.uc.mem_write(sp - self._PAINT_BYTES, b"\xc5" * self._PAINT_BYTES)

    def _stack_used(self, sp: int) -> None:
        if not self.measure_stack:
            return
        data = bytes(self.uc.mem_read(sp - self._PAINT_BYTES, self._PAINT_BYTES))
        k = (len(data) - len(data.lstrip(b"\xc5"))) & ~3      # untouched words below the deepest one
        if k == 0:
            raise PilError(f"the invocation used all {self._PAINT_BYTES} painted stack bytes: raise _PAINT_BYTES")
        self.s_stack.append(self._PAINT_BYTES - k)

    # --- the interface of CStep ---------------------------------------------------------
    def _profile_snapshot(self):
        if self.native is not None:
            ffi = self.native[0]
            return {k: bytes(ffi.buffer(self._acct_keep[k])) for k in ("diff", "taken")}
        return Counter(self.block_hits), Counter(self.taken_hits)

    def _profile_restore(self, snap) -> None:
        if self.native is not None:
            ffi = self.native[0]
            for k, b in snap.items():
                ffi.memmove(self._acct_keep[k], b, len(b))
        else:
            self.block_hits, self.taken_hits = snap

    def reset(self) -> None:
        """Cold start: ``ctrl_init`` (step level) or a power-up of the chip (ISR level: the
        backup SRAM lost). The start-up code is not part of the recorded costs nor of the
        profile."""
        self._guarded(self._reset, None)

    def mcu_reset(self, recorded_fault: int = 0, cause: str = "pin") -> None:
        """A reset of the MCU with its backup record.

        ISR level: the firmware reboots from its reset vector, RAM cleared, the backup SRAM
        kept, RCC_CSR with the flags of ``cause`` ("pin", "iwdg", "software"); the image's
        own record decides what is latched (``recorded_fault`` is ignored). Step level:
        ``ctrl_init``, then ``ctrl_latch(recorded_fault)`` when it is not 0 (as the SIL's
        :meth:`host_sim.sil.CStep.mcu_reset`)."""
        if self.level == "isr":
            self._guarded(self._reset, cause)
            return
        self._guarded(self._reset, None)
        if recorded_fault:
            self.latch(recorded_fault)

    def latch(self, fault: int) -> None:
        """``ctrl_latch(state, fault)``: latch fault bits and enter FAULT."""
        sp = self.sp0 if self.level == "step" else self.sp_isr
        self._run(self._addr("ctrl_latch"), sp, (self.p_state, fault))
        self.uc.reg_write(self._A.UC_ARM_REG_SP, sp)

    def _guarded(self, fn, *args) -> None:
        snap = self._profile_snapshot() if self.count else None
        try:
            fn(*args)
        finally:
            if snap is not None:
                self._profile_restore(snap)

    def _reset(self, cause: str | None = None) -> None:
        self._load(cause)
        self.boot = None
        self.period = None
        if self.level == "step":
            self._begin()
            self._run(self.f_init, self.sp0, (self.p_state,))
            self._end()
            self._stub_step = self._trampoline(0, self.f_step, (self.p_state, self.p_in, self.p_out))
            self._stub_obs = self._trampoline(4, self._addr("ctrl_observe"), (self.p_state,))
            self.uc.reg_write(self._A.UC_ARM_REG_SP, self.sp0)
            return
        # ISR level: from the vector table, up to main's idle point
        sp, reset = self.img.vector(0), self.img.vector(1)
        idle = self._idle_loop()
        self._begin()
        self._run(reset, sp, (), until=idle, lr=0xFFFF_FFFF)
        if self.link:                                   # the main loop, stopped at its idle point
            #: with count=True: the USART interrupt's and the main loop's executed instructions
            self.link_stats = {"usart_irqs": 0, "usart_irq_instructions_max": 0, "main_instructions": 0,
                               "main_slice_instructions_max": 0}
            self._idle_pc = idle
            self._save_main()
            self._slot_phase = 0.0
        res = self._end()
        self.boot = {"instructions": res[0], "cycles_est": res[1] + res[2] * self.model.branch_refill,
                     "flash_acr": self.regs.v.get(FLASH_ACR, 0), "sp": self.uc.reg_read(self._A.UC_ARM_REG_SP),
                     "iwdg_started": self.regs.iwdg_reloads > 0}
        # exception entry pushes the basic frame (8 words) with 8-byte alignment
        self.sp_isr = (self.boot["sp"] - 32) & ~7
        self.h_adc = self.img.vector(16 + ADC_IRQ) & ~1
        self.h_brk = self.img.vector(16 + BREAK_IRQ) & ~1
        if self._function_at(self.h_adc) != "ADC_IRQHandler":
            raise PilError(f"IRQ {ADC_IRQ} vector points at {self._function_at(self.h_adc)}, not ADC_IRQHandler")
        self.regs.iwdg_reloads = 0
        # TIM1: the compare values tim1_setup's UG loaded (ARR/2), active until the first update
        self.tim_active = tuple(self.regs.v.get(a, 0) for a in TIM1_CCR)
        self._stub_adc = self._trampoline(1, self.h_adc)
        self._stub_brk = self._trampoline(2, self.h_brk)
        self.h_pendsv = self.img.vector(14) & ~1
        if self._function_at(self.h_pendsv) != "PendSV_Handler":
            raise PilError(f"the PendSV vector points at {self._function_at(self.h_pendsv)}, not PendSV_Handler")
        self._stub_pendsv = self._trampoline(5, self.h_pendsv)
        if self.link:
            self.h_link = self.img.vector(16 + self.link_uart.irq) & ~1
            want = f"{self.link_uart.name}_IRQHandler"
            if self._function_at(self.h_link) != want:
                raise PilError(f"IRQ {self.link_uart.irq} vector points at {self._function_at(self.h_link)}, not {want}")
            self._stub_link = self._trampoline(3, self.h_link)
        self.uc.reg_write(self._A.UC_ARM_REG_SP, self.sp_isr)

    def _idle_loop(self) -> int:
        """Address of main's idle point: ``fw_idle`` (called once per pass of the main loop),
        or in an image without it, main's ``for (;;) {}`` (a branch to itself)."""
        if self.img.has_symbol("fw_idle"):
            return self.img.symbol("fw_idle").addr & ~1
        if self.link:
            raise PilError("link=True needs an image whose main loop calls fw_idle")
        if not self.img.has_symbol("main"):
            raise PilError("no main in the image")
        m = self.img.symbol("main")
        for a in range(m.addr, m.addr + m.size, 2):
            ins = self.insns.get(a)
            if ins is not None and ins.base == "b" and not ins.cond and ins.operands.split()[0] == f"{a:x}":
                return a
        raise PilError("main has no idle loop (b .)")

    def set_reference(self, id_q: int, iq_q: int, phi_bam: int) -> None:
        if self.img.has_symbol("ctrl_set_reference"):
            # as a debugger would: not an invocation, not in the costs nor in the profile
            sp = self.sp0 if self.level == "step" else self.sp_isr
            self._guarded(self._run, self._addr("ctrl_set_reference"), sp, (self.p_state, id_q, iq_q, phi_bam))
            self.uc.reg_write(self._A.UC_ARM_REG_SP, sp)
            return
        # not linked (the firmware never calls it): the same three stores
        for name, v in (("ref_id", id_q), ("ref_iq", iq_q), ("ref_phi", phi_bam)):
            self.uc.mem_write(self.p_state + self.ffi.offsetof("ctrl_state_t", name),
                              (v & 0xFFFF_FFFF).to_bytes(4, "little"))

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0, vdc: int | None = None) -> FixedOutput:
        """One control period on ADC codes (``vdc``: the DC-link code, None: ``VDC_NOM_CODE``)."""
        vdc = self.vdc_nom if vdc is None else int(vdc)
        if self.level == "isr":
            return self._step_isr(i_abc, ig_abc, v_abc, flags, vdc)
        self.uc.mem_write(self.p_in, _IN.pack(*i_abc, *ig_abc, *v_abc, vdc, flags))
        self._paint(self.sp0)
        self._begin()
        self._call(self._stub_step)
        if self.count:
            self._record(self._end())
        self._stack_used(self.sp0)
        if self.uc.mem_read(self.p_out + self._obs_off, 1)[0]:
            # the observer task the step requested, before the next period (costs apart)
            self._begin()
            self._call(self._stub_obs)
            if self.count:
                self._record_task(self._end())
        return self._read_out()

    def _exception(self, stub, record) -> int:
        """Run an exception handler through its stub to its return, its costs (with the
        entry and exit) given to ``record``; the cycles it took."""
        self._begin()
        c0 = self._cycles_now()
        self._call(stub)
        if self.count:
            record(self._end(self.model.exception_cycles))
        return self._cycles_now() - c0

    def _read_out(self, enable=None, ccr=None) -> FixedOutput:
        c0, c1, c2, en, state, _observe, fault, *tel = _OUT.unpack(self.uc.mem_read(self.p_out, _OUT.size))
        return FixedOutput(ccr=(c0, c1, c2) if ccr is None else ccr, enable=en if enable is None else enable,
                           state=state, fault=fault, telemetry=tuple(tel))

    def _step_isr(self, i_abc, ig_abc, v_abc, flags: int, vdc: int) -> FixedOutput:
        regs = self.regs
        v = regs.v
        # the update at the start of this period: the preloaded CCRs become active
        active = tuple(v.get(a, 0) for a in TIM1_CCR)
        moe_before = 1 if v.get(TIM1_BDTR, 0) & TIM_BDTR_MOE else 0
        for k, (sr, jdr) in enumerate(zip(ADC_SR, ADC_JDR)):   # the injected sequence has completed
            v[jdr[0]] = int(i_abc[k]) & 0xFFF               # JDR1: rank 1, converter current
            v[jdr[1]] = int(ig_abc[k]) & 0xFFF              # JDR2: rank 2, grid current
            v[jdr[2]] = int(v_abc[k]) & 0xFFF               # JDR3: rank 3, PCC voltage
            v[ADC_JDR4[k]] = (vdc if k == 0 else int(v_abc[k])) & 0xFFF  # JDR4: Vdc (ADC1), rank 3 again
            v[sr] = v.get(sr, 0) | ADC_SR_JEOC | ADC_SR_JSTRT
        # the enable input: driven to its active level, or released to its pull
        regs.drive(self.enable_port, self.enable_pin, self.enable_active_high if flags & CTRL_IN_ENABLE else None)
        regs.bkin = bool(flags & CTRL_IN_BREAK)
        if self.link:
            self._main_unmask(0x10)                     # the control interrupt waits for BASEPRI to drop
            self._isr_sp()
        if regs.bkin:
            v[TIM1_SR] = v.get(TIM1_SR, 0) | TIM_SR_BIF    # break: BIF, MOE cleared asynchronously
            v[TIM1_BDTR] = v.get(TIM1_BDTR, 0) & ~TIM_BDTR_MOE
            if v.get(TIM1_DIER, 0) & TIM_DIER_BIE:          # the break interrupt preempts (priority 0)
                self._begin()
                self._call(self._stub_brk)
                self._end(self.model.exception_cycles)
        if flags & CTRL_IN_RESET:
            self.uc.mem_write(self._addr("fw_reset_request"), (1).to_bytes(4, "little"))
        self._paint(self.sp_isr)
        isr_cycles = self._exception(self._stub_adc, self._record)
        self._stack_used(self.sp_isr)
        task_cycles = 0
        if regs.pendsv:
            # the observer task (PendSV, priority 0x80): it runs when the ISR ends, to its end
            # here (the firmware's control ISR may preempt it; its result is read only N
            # periods later, so the outcome is the same when it meets that deadline, which
            # cost_summary checks from the recorded costs)
            if self.link:
                self._main_unmask(self.PRIO_OBS)
            regs.pendsv = False
            task_cycles = self._exception(self._stub_pendsv, self._record_task)
        regs.bkin = False
        ccr = (v.get(TIM1_CCR[0], 0), v.get(TIM1_CCR[1], 0), v.get(TIM1_CCR[2], 0))
        enable = 1 if v.get(TIM1_BDTR, 0) & TIM_BDTR_MOE else 0
        self.period = {"active_ccr": active, "moe_before": moe_before, "moe_after": enable, "preload": ccr,
                       "isr_end_cycles": self.adc_seq_cycles + isr_cycles}
        out = self._read_out(enable=enable, ccr=ccr)
        if self.link:
            self._background(isr_cycles + task_cycles)
        return out

    # --- the main loop and the link's USART (link=True) --------------------------------------
    #: cycles per instruction the main loop is given in the emulation (flash wait states,
    #: branches): its share of a period in instructions is the cycles left over this
    MAIN_CPI = 1.5
    #: the link's interrupt priority (link_uart.c: PRIO_LINK)
    PRIO_LINK = 0xC0
    #: the observer task's (control.c: PRIO_OBSERVER, PendSV)
    PRIO_OBS = 0x80

    def _isr_sp(self) -> None:
        """An interrupt's stack: below the main loop's, past the extended (FPU) frame."""
        sp = self._main_sp - 104
        self.sp_isr = sp & ~7
        self.uc.reg_write(self._A.UC_ARM_REG_SP, self.sp_isr)

    @property
    def _main_sp(self) -> int:
        return self._main_ctx_sp

    def _save_main(self) -> None:
        A, uc = self._A, self.uc
        self._main_ctx = uc.context_save()
        self._main_ctx_sp = uc.reg_read(A.UC_ARM_REG_SP)
        self._main_mask = (uc.reg_read(A.UC_ARM_REG_PRIMASK), uc.reg_read(A.UC_ARM_REG_BASEPRI))
        self._main_idle = uc.reg_read(A.UC_ARM_REG_PC) == self._idle_pc

    def _masked(self, prio: int) -> bool:
        primask, basepri = self._main_mask
        return bool(primask & 1) or (basepri != 0 and basepri <= prio)

    def _main_unmask(self, prio: int) -> None:
        """Run the main loop on until an interrupt of priority ``prio`` is no longer masked."""
        for _ in range(10_000):
            if not self._masked(prio):
                return
            self._run_main(4)
        raise PilError(f"the main loop kept interrupts of priority {prio:#x} masked for 40000 instructions")

    def _run_main(self, max_insns: int) -> None:
        """Resume the main loop for at most ``max_insns`` instructions, or until it is back
        at its idle point (from there: one more pass)."""
        A, U, uc = self._A, self._U, self.uc
        uc.context_restore(self._main_ctx)
        pc = uc.reg_read(A.UC_ARM_REG_LR) if self._main_idle else uc.reg_read(A.UC_ARM_REG_PC)
        self._begin()
        try:
            uc.emu_start(pc | 1, self._idle_pc, count=max(1, int(max_insns)))
            # never stop inside an IT block (its state lives in xPSR): on to its end
            for _ in range(4):
                xpsr = uc.reg_read(A.UC_ARM_REG_XPSR)
                if not (xpsr >> 25 & 3 or xpsr >> 10 & 0x3F) or uc.reg_read(A.UC_ARM_REG_PC) == self._idle_pc:
                    break
                uc.emu_start(uc.reg_read(A.UC_ARM_REG_PC) | 1, self._idle_pc, count=1)
        except U.UcError as e:
            pc = uc.reg_read(A.UC_ARM_REG_PC)
            raise PilError(f"emulation fault in the main loop at pc={pc:#010x} ({self._function_at(pc)}): {e}") from None
        if self.native is not None and self._acct.bad:
            raise PilError(f"executed code outside the disassembled image at {self._acct.bad_addr:#010x}")
        n = self._end()[0]
        self._save_main()
        st = self.link_stats
        st["main_instructions"] += n
        st["main_slice_instructions_max"] = max(st["main_slice_instructions_max"], n)

    def _link_irq(self) -> None:
        """The USART's interrupt, taken while it is pending (at most a few times)."""
        for _ in range(4):
            if not self.uart.irq_pending() or self._masked(self.PRIO_LINK):
                return
            self._isr_sp()
            self._begin()
            self._call(self._stub_link)
            n = self._end(self.model.exception_cycles)[0]
            st = self.link_stats
            st["usart_irqs"] += 1
            st["usart_irq_instructions_max"] = max(st["usart_irq_instructions_max"], n)
            self._woken = True

    def _background(self, isr_cycles: int) -> None:
        """The rest of the period after the control ISR: the main loop (woken by the ISR)
        and the line's byte times, each followed by the USART's interrupt when it is
        pending. Times in cycles from the period's start (the update); the main loop runs
        :attr:`MAIN_CPI` cycles per instruction in the gaps."""
        period = F_CPU_HZ / self.f_pwm_hz
        bc = self.uart.byte_cycles
        slots = []
        t = self._slot_phase
        while t < period:
            slots.append(t)
            t += bc
        self._slot_phase = t - period
        t_now = float(self.adc_seq_cycles + isr_cycles)
        self._woken = True                             # the ISR's output and count are new
        t_isr = t_now
        for ts in slots:
            if ts > t_now and (self._woken or not self._main_idle):
                self._woken = False
                self._run_main((ts - t_now) / self.MAIN_CPI)
            t_now = max(t_now, ts)
            if self.uart.busy():
                self.uart.tick()                       # the line and the DMA run during the ISR too
            if ts >= t_isr:
                self._link_irq()                       # the USART's interrupt waits for the control ISR's end
        if slots and slots[-1] < t_isr:
            self._link_irq()
        if t_now < period and (self._woken or not self._main_idle):
            self._woken = False
            self._run_main((period - t_now) / self.MAIN_CPI)

    # --- the backup record, the reset cause, a processor fault (ISR level) -------------------
    #: fw_backup_record_t (firmware.h), word by word
    BACKUP_FIELDS = ("magic", "fault", "fault_check", "isr_count", "pc", "reset_cause", "boots")

    def backup_record(self) -> dict:
        """The backup SRAM's record as it is (``valid``: the magic and the check hold)."""
        r = {name: self.regs.bkp_word(4 * k) for k, name in enumerate(self.BACKUP_FIELDS)}
        r["valid"] = r["magic"] == self.img_magic() and r["fault_check"] == (~r["fault"] & 0xFFFF_FFFF)
        return r

    @staticmethod
    def img_magic() -> int:
        return 0x504C4C31                                   # FW_BKP_MAGIC ("PLL1")

    def reset_cause(self) -> dict:
        """What the firmware read at this boot: ``rcc_csr`` (fw_reset_cause), ``latched`` (the
        fault bits it latched, fw_boot_latch) and the flags by name; ``csr_now``: RCC_CSR now
        (0 in the flag bits after the firmware's RMVF)."""
        from .regs import CSR_FLAGS
        csr = self._word("fw_reset_cause")
        out = {"rcc_csr": csr, "latched": self._word("fw_boot_latch"),
               "csr_now": self.regs.get(RCC_CSR)}
        out.update({name.lower(): bool(csr & bit) for name, bit in CSR_FLAGS.items()})
        return out

    def _word(self, sym: str) -> int:
        return int.from_bytes(self.uc.mem_read(self._addr(sym), 4), "little")

    def processor_fault(self, pc: int = 0x0800_1234, handler: str = "HardFault") -> None:
        """A processor fault at ``pc`` (the exception taken from thread mode, MSP): the
        firmware's ``<handler>_Handler`` runs on a basic frame holding ``pc``; it must clear
        MOE and request a reset (SCB_AIRCR), after which the MCU reboots (cause
        "software"). Raises :class:`PilError` if the handler does not request the reset."""
        if self.level != "isr":
            raise PilError("processor_fault needs the ISR level")
        A, uc = self._A, self.uc
        frame = (self.sp_isr - 32) & ~7
        words = (0, 0, 0, 0, 0, 0xFFFF_FFFF, pc | 0, 0x0100_0000)   # r0-r3, r12, lr, pc, xpsr
        uc.mem_write(frame, b"".join(w.to_bytes(4, "little") for w in words))
        entry = self._addr(f"{handler}_Handler")
        uc.reg_write(A.UC_ARM_REG_SP, frame)
        uc.reg_write(A.UC_ARM_REG_LR, 0xFFFF_FFF9)           # EXC_RETURN: thread mode, MSP
        self.regs.reset_requested = False
        try:
            uc.emu_start(entry | 1, 0, count=self.MAX_INSNS)
        except self._U.UcError as e:
            pc_now = uc.reg_read(A.UC_ARM_REG_PC)
            raise PilError(f"emulation fault at pc={pc_now:#010x} ({self._function_at(pc_now)}): {e}") from None
        self.fault_moe = 1 if self.regs.v.get(TIM1_BDTR, 0) & TIM_BDTR_MOE else 0
        if not self.regs.reset_requested:
            raise PilError(f"{handler}_Handler did not request a reset (SCB_AIRCR.SYSRESETREQ)")
        self._guarded(self._reset, "software")

    def outputs_struct(self) -> FixedOutput:
        """``ctrl_output_t`` as the step wrote it (ISR level: ``fw_ctrl_out``, with its own
        ``enable`` and ``ccr``, before the ISR's clamp and MOE gating)."""
        return self._read_out()

    def state_tuple(self) -> tuple:
        ffi = self.ffi
        s = ffi.from_buffer("ctrl_state_t *", self.uc.mem_read(self.p_state, ffi.sizeof("ctrl_state_t")))
        out = []
        for name, _, n, _ in STATE_FIELDS:
            val = getattr(s, name)
            out.extend(list(val) if n > 1 else [val])
        return tuple(out)

    def set_state_tuple(self, t) -> None:
        ffi = self.ffi
        s = ffi.new("ctrl_state_t *")
        t = list(t)
        k = 0
        for name, _, n, _ in STATE_FIELDS:
            setattr(s, name, t[k:k + n] if n > 1 else t[k])
            k += n
        self.uc.mem_write(self.p_state, bytes(ffi.buffer(s)))

    def firmware_telemetry(self) -> dict:
        """The firmware's ``fw_telemetry`` (ISR level): its own DWT cycle measurement etc."""
        a = self._addr("fw_telemetry")
        names = ("isr_cycles", "isr_cycles_max", "isr_count", "isr_overruns", "break_count", "obs_cycles",
                 "obs_cycles_max")
        w = [int.from_bytes(self.uc.mem_read(a + 4 * k, 4), "little") for k in range(len(names))]
        out = dict(zip(names, w))
        out["iwdg_reloads"] = self.regs.iwdg_reloads
        return out

    # --- costs ----------------------------------------------------------------------------
    def cost_summary(self) -> dict:
        """Instructions and estimated cycles per recorded invocation (see :mod:`host_sim.pil`)."""
        n = len(self.s_insns)
        if n == 0:
            return {"level": self.level, "invocations": 0}
        P = self.model.branch_refill
        cyc = [b + P * t for b, t in zip(self.s_base, self.s_taken)]
        budget = F_CPU_HZ / self.f_pwm_hz
        k_max = max(range(n), key=cyc.__getitem__)
        ws = self.model.flash_wait_states
        cold = [c + ws * (a + b) for c, a, b in zip(cyc, self.s_ilines, self.s_dlines)]
        out = {
            "level": self.level,
            "invocations": n,
            "isr_instructions_max": max(self.s_insns),
            "isr_instructions_mean": sum(self.s_insns) / n,
            "isr_instructions_min": min(self.s_insns),
            "isr_cycles_est_max": max(cyc),
            "isr_cycles_est_mean": sum(cyc) / n,
            "isr_cycles_est_min": min(cyc),
            "isr_cycles_est_max_lo": max(b + t for b, t in zip(self.s_base, self.s_taken)),      # P = 1
            "isr_cycles_est_max_hi": max(b + 3 * t for b, t in zip(self.s_base, self.s_taken)),  # P = 3
            "isr_taken_branches_max": max(self.s_taken),
            "isr_divisions_max": max(self.s_div),
            "cycle_budget": budget,
            "cpu_load_est_pct": 100.0 * max(cyc) / budget,         # the realistic model below replaces it
            "cpu_load_est_zero_ws_pct": 100.0 * max(cyc) / budget,
            "cpu_load_est_mean_pct": 100.0 * (sum(cyc) / n) / budget,
            "cpu_load_model": "zero wait states",
            "worst_invocation": k_max,
            "f_cpu_hz": F_CPU_HZ,
            "f_pwm_hz": self.f_pwm_hz,
            "branch_refill": P,
            "exception_cycles": self.model.exception_cycles if self.level == "isr" else 0,
            "flash_code_lines_max": max(self.s_ilines),
            "flash_code_lines_mean": sum(self.s_ilines) / n,
            "isr_cycles_cold_cache_max": max(cold),
            "cpu_load_cold_cache_pct": 100.0 * max(cold) / budget,
        }
        if self.flash_stats:
            out["flash_data_lines_max"] = max(self.s_dlines)
            out["flash_data_reads_max"] = max(self.s_dreads)
        if self.native is not None:                      # the ART cache model
            dm = self.s_dmiss if self.flash_stats else [0] * n
            pf = [c + ws * (j + d) for c, j, d in zip(cyc, self.s_imiss_jump, dm)]
            npf = [c + ws * (m + d) for c, m, d in zip(cyc, self.s_imiss, dm)]
            out.update({
                "icache_misses_max": max(self.s_imiss),
                "icache_misses_mean": sum(self.s_imiss) / n,
                "icache_misses_nonsequential_max": max(self.s_imiss_jump),
                "isr_cycles_art_prefetch_max": max(pf),
                "isr_cycles_art_prefetch_mean": sum(pf) / n,
                "isr_cycles_art_noprefetch_max": max(npf),
                "cpu_load_art_prefetch_pct": 100.0 * max(pf) / budget,
                "cpu_load_art_noprefetch_pct": 100.0 * max(npf) / budget,
            })
            if self.flash_stats:
                out["dcache_misses_max"] = max(self.s_dmiss)
            # the flash as it is: 5 wait states, the ART's caches, the prefetch as the
            # firmware set FLASH_ACR.PRFTEN at the boot (step level: no boot, taken as on)
            prf = True if not self.boot else bool(self.boot["flash_acr"] & FLASH_ACR_PRFTEN)
            real = pf if prf else npf
            out["isr_cycles_realistic_max"] = max(real)
            out["isr_cycles_realistic_mean"] = sum(real) / n
            out["cpu_load_est_pct"] = 100.0 * max(real) / budget
            out["cpu_load_model"] = (f"{ws} flash wait states, ART I-cache 64 lines and D-cache 8 lines, prefetch "
                                     f"{'on' if prf else 'off'}, " + ("code and data reads" if self.flash_stats else
                                                                     "code fetches only (flash_stats off)"))
        out.update(self._task_summary(out))
        if self.s_stack:
            out["stack_bytes_measured_max"] = max(self.s_stack)   # without the exception frame
        if self.boot:
            out["boot_instructions"] = self.boot["instructions"]
            out["flash_acr"] = self.boot["flash_acr"]
        return out

    def _task_summary(self, isr: dict) -> dict:
        """The observer task's costs, and the load and deadline with it.

        Over the N periods between its requests the CPU runs N control ISRs and one task,
        so the worst load is (N ISR_max + task_max) / (N period), and the task meets its
        deadline when that is below 100 %. The ``cpu_load_*`` keys become these (the
        ``isr_cycles_*`` keys stay per ISR); the mean is the run's total over its periods.
        """
        t = self._tseries
        m = len(t[0])
        if m == 0:
            return {"observer_runs": 0}
        P = self.model.branch_refill
        ws = self.model.flash_wait_states
        cyc = [b + P * k for b, k in zip(t[1], t[2])]
        out = {"observer_runs": m, "observer_instructions_max": max(t[0]),
               "observer_instructions_mean": sum(t[0]) / m, "observer_cycles_est_max": max(cyc)}
        n = self.obs_n
        if not n:
            return out
        budget = F_CPU_HZ / self.f_pwm_hz
        load = lambda isr_max, task_max: 100.0 * (n * isr_max + task_max) / (n * budget)
        out["observer_decimation"] = n
        out["cpu_load_est_zero_ws_pct"] = load(isr["isr_cycles_est_max"], max(cyc))
        out["cpu_load_est_pct"] = out["cpu_load_est_zero_ws_pct"]      # the realistic model below replaces it
        isr_total = isr["isr_cycles_est_mean"] * isr["invocations"]
        out["cpu_load_est_mean_pct"] = 100.0 * (isr_total + sum(cyc)) / (isr["invocations"] * budget)
        if self.native is not None:
            dm = t[9] if self.flash_stats else [0] * m
            pf = max(c + ws * (j + d) for c, j, d in zip(cyc, t[8], dm))
            npf = max(c + ws * (i + d) for c, i, d in zip(cyc, t[7], dm))
            prf = True if not self.boot else bool(self.boot["flash_acr"] & FLASH_ACR_PRFTEN)
            out["observer_cycles_realistic_max"] = pf if prf else npf
            out["cpu_load_art_prefetch_pct"] = load(isr["isr_cycles_art_prefetch_max"], pf)
            out["cpu_load_art_noprefetch_pct"] = load(isr["isr_cycles_art_noprefetch_max"], npf)
            out["cpu_load_est_pct"] = out["cpu_load_art_prefetch_pct" if prf else "cpu_load_art_noprefetch_pct"]
        out["observer_deadline_met"] = out["cpu_load_est_pct"] < 100.0
        return out

    def profile(self) -> dict:
        """Executed instructions and estimated cycles per C function, per control period on
        average (the control ISR, and the observer task's runs spread over the periods).

        ``inclusive``: every function on the inline chain of an instruction (``ctrl_step``
        includes everything it inlined; calls are not followed: ``ADC_IRQHandler`` does not
        include ``ctrl_step``); ``self``: the innermost function only (sums to the total);
        ``observer_sections``: the lines of ``observer`` (least squares and solve) grouped
        under the nearest preceding comment of the generated C. Cycles: each instruction's
        non-pipelined cost plus the refill of its taken branches.
        """
        n_inv = max(1, len(self.s_insns))
        img = self.img
        P = self.model.branch_refill
        execd, taken = self._exec_counts()
        incl: Counter = Counter()
        self_: Counter = Counter()
        cyc_incl: Counter = Counter()
        sections: Counter = Counter()
        labels = self._observer_labels()
        for a, h in execd.items():
            cyc = h * self.insns[a].cycles + P * taken.get(a, 0)
            chain = img.inline_chain(a)
            seen = set()
            for nm, _ in chain:
                if nm not in seen:
                    seen.add(nm)
                    incl[nm] += h
                    cyc_incl[nm] += cyc
            self_[chain[-1][0]] += h
            for nm, line in chain:
                if nm == "observer" and labels:
                    k = bisect.bisect_right(labels, (line, "\uffff")) - 1
                    sections[labels[k][1] if k >= 0 else "observer"] += h
                    break
        f = 1.0 / n_inv
        return {
            "invocations": len(self.s_insns),
            "inclusive": {k: v * f for k, v in incl.most_common()},
            "inclusive_cycles": {k: v * f for k, v in cyc_incl.most_common()},
            "self": {k: v * f for k, v in self_.most_common()},
            "observer_sections": {k: v * f for k, v in sections.most_common()},
        }

    def _observer_labels(self) -> list[tuple[int, str]]:
        """(line, comment) of the comments inside ``observer`` of the generated C."""
        p = self.elf.parent.parent / "generated" / "pllc_controller.c"
        if not p.is_file():
            return []
        out, inside = [], False
        for k, line in enumerate(p.read_text().splitlines(), 1):
            if re.match(r"^static .*\bobserver\(", line):
                inside = True
                out.append((k, "observer entry"))
                continue
            if inside and line.startswith("}"):
                break
            m = re.match(r"^\s*/\*\s*(.*?)(?:\s*\*/)?$", line)
            if inside and m and m.group(1):
                out.append((k, m.group(1)[:60]))
            elif inside and re.match(r"^\s*tustin\(", line) and not any(o[1] == "F(p) filters (tustin)"
                                                                       for o in out):
                out.append((k, "F(p) filters (tustin)"))
        return out



def make_pil_adapter(cfg: Config, p_ref_w: float, level: str = "step", flash_stats: bool = False):
    """The PIL behind the closed-loop runner's adapter interface (``flash_stats``: the
    D-cache model's data reads, for the realistic load figure)."""
    from host_sim.adapters import IntegerAdapter
    return IntegerAdapter(cfg, p_ref_w, PilStep(cfg, level, flash_stats=flash_stats))


def pil_cost_summary(step) -> dict:
    """Cost keys of a :class:`PilStep` (or an adapter holding one as ``impl``):
    ``isr_instructions_max``, ``isr_instructions_mean``, ``isr_cycles_est_max``,
    ``isr_cycles_est_mean``, ``cpu_load_est_pct``, ``invocations`` and more."""
    step = getattr(step, "impl", step)
    return step.cost_summary()

