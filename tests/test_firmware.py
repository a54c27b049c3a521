"""The STM32F407 firmware image, checked on the ELF (pll_codegen.elfcheck).

* the vector table points at the control ISR (ADC_IRQHandler), the break ISR
  (TIM1_BRK_TIM9_IRQHandler) and the fault handler, with the Thumb bit set;
* the control ISR and its callees use no FP instruction; no build contains a
  software double-precision helper;
* flash, SRAM and CCM use are under the chip's limits; the ISR's worst-case
  stack from -fstack-usage is reported and fits the linker's stack reserve;
* a change of the TOML (20 kHz PWM, 1.0 us dead time, a 25 MHz crystal) changes
  the generated constants and the machine code; impossible requests are refused
  with a ConfigError naming the field.

The default image is built once per module into a temporary folder (~2 s). The
board-only variants reuse the default configuration's Q formats (the range
analysis depends on the control loop, not on the dead time or the crystal), so
they cost one build each; the 20 kHz variant needs its own range analysis
(~20 s on the first run, then cached under ~/.cache/pll-codegen) and is marked
slow. The analysis itself is tested on a small probe ELF with known properties.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("elftools", reason="pyelftools not installed (pip install -e '.[pil]')")

from pll_codegen import board as B  # noqa: E402
from pll_codegen import elfcheck as E  # noqa: E402
from pll_codegen import firmware_build  # noqa: E402
from pll_codegen.config import ConfigError, load_config, with_overrides  # noqa: E402
from pll_codegen.firmware_build import build_firmware, toolchain_missing  # noqa: E402
from pll_codegen.quantise import FixedParams, params_for  # noqa: E402

_MISSING = toolchain_missing() or (None if shutil.which("arm-none-eabi-objdump") else
                                   "arm-none-eabi-objdump not found: apt-get install binutils-arm-none-eabi")
pytestmark = pytest.mark.skipif(_MISSING is not None, reason=f"no ARM toolchain: {_MISSING}")

REGS = Path(__file__).resolve().parent.parent / "firmware_stm32f407" / "include" / "stm32f407_regs.h"
ARCH = ["-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"]
FAULTS = ("NMI", "HardFault", "MemManage", "BusFault", "UsageFault")


def irq_number(name: str) -> int:
    """An IRQ number from the firmware's register header (checked against the SVD by test_svd)."""
    m = re.search(rf"#define\s+{name}\s+(\d+)u", REGS.read_text())
    assert m, f"{name} not in {REGS.name}"
    return int(m.group(1))


def board_macro(build, name: str) -> str:
    m = re.search(rf"^#define\s+{name}\s+(\S+)", (build.generated / "board_config.h").read_text(), re.M)
    assert m, f"{name} not in board_config.h"
    return m.group(1)


def immediates(img: E.ElfImage, func: str) -> set[int]:
    """Every immediate (#n) and literal-pool word of a function."""
    out = set()
    for ins in img.function(func).instructions:
        if ins.is_data:
            out |= {int(w, 16) for w in re.findall(r"0x[0-9a-f]+", ins.operands)}
        else:
            out |= {int(v) for v in re.findall(r"#(-?\d+)\b", ins.operands)}
    return out


def pllcfgr(m: int, n: int, p: int, q: int) -> int:
    """RCC_PLLCFGR from HSE (RM0090: PLLM[5:0], PLLN[14:6], PLLP[17:16], PLLSRC 22, PLLQ[27:24])."""
    return m | n << 6 | (p // 2 - 1) << 16 | 1 << 22 | q << 24


# --- builds -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def default_cfg():
    return load_config()


@pytest.fixture(scope="module")
def default_formats(default_cfg):
    return params_for(default_cfg).formats


@pytest.fixture(scope="module")
def fw(default_cfg, tmp_path_factory):
    return build_firmware(default_cfg, root=tmp_path_factory.mktemp("fw-default"))


@pytest.fixture(scope="module")
def img(fw):
    return E.ElfImage(fw.elf)


@pytest.fixture(scope="module")
def report(fw):
    return E.firmware_report(fw)


@pytest.fixture(scope="module")
def build_board_variant(default_formats, tmp_path_factory):
    """Build a configuration that differs from the default in board fields only, with the
    default's Q formats (no new range analysis: those fields do not change the loop)."""
    def build(cfg):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(firmware_build, "params_for", lambda c: FixedParams(c, default_formats))
            return build_firmware(cfg, root=tmp_path_factory.mktemp("fw-variant"))
    return build


# --- vector table --------------------------------------------------------------------------

def test_vector_table_initial_sp_and_reset(img):
    vt = img.vector_table()
    assert len(vt) == 16 + 82
    assert vt[0].value == img.symbol("_estack").addr == 0x2002_0000      # top of the 128 KiB SRAM
    assert vt[0].value % 8 == 0                                          # AAPCS: 8-byte aligned
    assert vt[1].thumb and img.function_at(vt[1].target).name == "Reset_Handler"
    assert img.symbol("Reset_Handler").addr == vt[1].target


def test_vector_table_points_at_control_break_and_fault_handlers(img):
    vt = img.vector_table()
    adc = vt[16 + irq_number("ADC_IRQn")]
    brk = vt[16 + irq_number("TIM1_BRK_TIM9_IRQn")]
    assert adc.thumb and brk.thumb
    # The strong definitions of control.c, not the weak Default_Handler aliases.
    assert img.function_at(adc.target).name == "ADC_IRQHandler"
    assert img.function_at(brk.target).name == "TIM1_BRK_TIM9_IRQHandler"
    assert adc.names == ("ADC_IRQHandler",) and brk.names == ("TIM1_BRK_TIM9_IRQHandler",)
    default = img.function("Default_Handler")
    fault = img.function("fw_fault_handler")
    for exc in FAULTS:
        e = next(v for v in vt if v.exception == exc)
        assert e.thumb and f"{exc}_Handler" in e.names, (exc, e)
        # NMI: the default handler; the processor faults: the recording handler (backup.c)
        assert e.target == (default.addr if exc == "NMI" else fault.addr), exc
    # Both switch the power stage off: they write TIM1 (BDTR.MOE = 0).
    tim1 = int(re.search(r"#define\s+TIM1_BASE\s+0x([0-9A-Fa-f]+)u", REGS.read_text()).group(1), 16)
    assert any(tim1 <= v < tim1 + 0x400 for v in immediates(img, "Default_Handler"))
    assert tim1 + 0x44 in immediates(img, "fw_fault_handler")


def test_fault_handler_clears_moe_first_without_a_stack(img):
    """The processor-fault handler's first store is TIM1_BDTR (MOE cleared) and nothing before
    it touches the stack (a stack overflow may be the fault); it then takes a fresh stack and
    branches to the C part, which requests the reset (SCB_AIRCR)."""
    ins = [i for i in img.function("fw_fault_handler").instructions if not i.is_data]
    first_store = next(k for k, i in enumerate(ins) if i.mnemonic.startswith("str"))
    assert all("sp" not in i.operands and not i.mnemonic.startswith(("push", "stm")) for i in ins[:first_store + 1])
    assert "bic" in [i.mnemonic.split(".")[0] for i in ins[:first_store]]
    assert any(i.mnemonic.startswith("mov") and i.operands.startswith("sp") for i in ins)
    assert 0x05FA0004 in immediates(img, "fw_fault_reset")                 # SCB_AIRCR: VECTKEY | SYSRESETREQ


def test_vector_table_every_entry_is_a_thumb_function_start(img):
    starts = {f.addr for f in img.functions.values()}
    for e in img.vector_table()[1:]:
        if e.exception is None:
            assert e.value == 0, e                                       # reserved slot
            continue
        assert e.thumb and e.target in starts and e.names, e


# --- floating point ------------------------------------------------------------------------

@pytest.mark.parametrize("fn", ["gpio_setup", "adc_setup", "tim1_setup", "backup_boot"])
def test_rcc_clock_enables_are_followed_by_a_dsb(img, fn):
    """ES0182 2.1.13: after a peripheral clock enable (the function's first store, to an
    RCC_*ENR), a DSB before any other register access; between them only the read-back."""
    ins = [i for i in img.function(fn).instructions if not i.is_data]
    first_store = next(k for k, i in enumerate(ins) if i.mnemonic.startswith("str"))
    dsb = next((k for k in range(first_store, len(ins)) if ins[k].mnemonic.startswith("dsb")), None)
    assert dsb is not None, f"{fn}: no DSB after the clock enable"
    between = [str(i) for i in ins[first_store + 1:dsb] if i.mnemonic.startswith(("ldr", "str"))]
    assert len(between) <= 1 and all(" ldr" in " " + b.split(": ", 1)[1] for b in between), (fn, between)


def test_control_isr_and_callees_have_no_fp_instructions(img, report):
    g = img.call_graph("ADC_IRQHandler")
    assert "ctrl_step" in g.functions                                    # the generated step
    assert g.unknown == []                                               # no indirect call
    assert report["isr_fp_instructions"] == []
    assert report["break_fp_instructions"] == []
    # the observer task, which the control ISR preempts: no FPU either (its frame stays basic)
    assert "ctrl_observe" in img.call_graph("PendSV_Handler").functions
    assert report["observer_fp_instructions"] == []
    assert 0 < report["stack_bytes_observer"] < report["stack_bytes_total"]


def test_no_software_double_in_the_default_build(img, report):
    sd = img.soft_double()
    assert sd == {"symbols": [], "calls": []}
    assert report["soft_double_symbols"] == [] and report["soft_double_calls"] == []


# --- memory and stack ----------------------------------------------------------------------

def test_memory_use_under_the_chip_limits(fw, img, report):
    assert 0 < report["flash_bytes"] < 1024 * 1024
    assert 0 < report["ram_bytes"] < 128 * 1024
    assert 0 < report["ccm_bytes"] < 64 * 1024
    # Cross-check with binutils: Berkeley text + data = the flash image (no gaps here).
    out = subprocess.run(["arm-none-eabi-size", str(fw.elf)], capture_output=True, text=True,
                         check=True).stdout.splitlines()[1].split()
    text, data, bss = map(int, out[:3])
    assert report["flash_bytes"] == text + data
    mem = report["memory"]
    assert mem["sram"]["sum"] + mem["ccm"]["sum"] == data + bss       # .data, .bss, reserve, .ccmbss
    # The controller state lives in CCM (data only, no DMA).
    ccm = E.STM32F407VG_REGIONS[2]
    for name in ("ctrl_state", "ctrl_in", "fw_ctrl_out"):
        assert ccm.contains(img.symbol(name).addr), name


def test_isr_worst_case_stack_from_stack_usage(fw, report, capsys):
    su = E.read_stack_usage(fw.elf.parent)
    path = report["isr_stack_path"]
    assert [n for n, _, _ in path][:2] == ["ADC_IRQHandler", "ctrl_step"]
    for name, nbytes, src in path:
        assert nbytes is not None, name
        # Our code's frames come from -fstack-usage; library code (newlib's memset) has no .su
        # and gets the bound read from its disassembly.
        assert src == (".su static" if name in su else "disassembly"), (name, src)
        if name in su:
            assert nbytes == max(c[1] for c in su[name])
    assert report["stack_bytes_isr_frames"] == sum(b for _, b, _ in path)
    assert report["stack_bytes_isr"] == report["stack_bytes_isr_frames"] + E.exception_frame_bytes(True)
    assert report["stack_bytes_isr_basic"] == report["stack_bytes_isr_frames"] + E.exception_frame_bytes(False)
    assert report["unknown"] == []
    # Thread + control ISR + break ISR + a fault fit the linker's reserve (_min_stack).
    assert report["stack_bytes_total"] <= report["stack_reserve_bytes"]
    assert report["stack_bytes_thread"] + report["stack_bytes_isr"] <= report["stack_reserve_bytes"]
    assert report["isr_static_instructions"] > 100
    with capsys.disabled():
        print("\n" + E.format_report(report))


def test_disassembly_frames_agree_with_stack_usage(fw, img):
    """The fallback for code without a .su entry (newlib) gives the same frames as GCC."""
    su = E.read_stack_usage(fw.elf.parent)
    checked = 0
    for f in img.functions.values():
        fr = E._frame(f, su)
        if f.name == "fw_fault_handler" or "HardFault_Handler" in f.names:
            continue                    # naked (no prologue at all): the disassembly reads no frame
        if fr.source.startswith(".su"):
            assert E._disassembly_frame(f) == fr.bytes, f.name
            checked += 1
    assert checked >= 10


# --- configuration changes -----------------------------------------------------------------

def test_dead_time_1us_changes_dtg_and_the_image(fw, img, default_cfg, build_board_variant):
    b = build_board_variant(with_overrides(default_cfg, board={"dead_time_ns": 1000.0}))
    assert board_macro(fw, "TIM1_BDTR_DTG") == "0xBEu"                  # 1.5 us default
    assert board_macro(b, "TIM1_BDTR_DTG") == "0x94u"                   # 1.0 us
    assert b.bin.read_bytes() != fw.bin.read_bytes()
    # The BDTR word reaches tim1_setup: same bits, DTG 0xBE -> 0x94.
    old = [v for v in immediates(img, "tim1_setup") if v & 0xFF == 0xBE and v & (1 << 12)]
    assert len(old) == 1
    assert old[0] ^ 0xBE ^ 0x94 in immediates(E.ElfImage(b.elf), "tim1_setup")
    assert E.ElfImage(b.elf).soft_double()["symbols"] == []


def test_hse_25mhz_changes_the_pll_and_the_image(fw, default_cfg, build_board_variant):
    b = build_board_variant(with_overrides(default_cfg, board={"hse_hz": 25e6}))
    c = B.clock_tree(25e6, 168e6)
    assert (c.pllm, c.plln, c.pllp, c.pllq) == (25, 336, 2, 7)          # 1 MHz VCO input
    assert board_macro(b, "BOARD_HSE_HZ") == "25000000u"
    assert board_macro(b, "RCC_PLL_M") == "25u" and board_macro(b, "RCC_PLL_N") == "336u"
    assert board_macro(fw, "RCC_PLL_M") == "4u" and board_macro(fw, "RCC_PLL_N") == "168u"
    assert b.bin.read_bytes() != fw.bin.read_bytes()
    # The PLLCFGR word in clock_setup follows.
    assert pllcfgr(4, 168, 2, 7) in immediates(E.ElfImage(fw.elf), "clock_setup")
    img25 = E.ElfImage(b.elf)
    assert pllcfgr(25, 336, 2, 7) in immediates(img25, "clock_setup")
    assert img25.soft_double()["symbols"] == []


@pytest.mark.slow
def test_pwm_20khz_changes_arr_and_the_image(fw, default_cfg, tmp_path_factory):
    cfg = with_overrides(default_cfg, converter={"f_pwm_hz": 20000.0})
    b = build_firmware(cfg, root=tmp_path_factory.mktemp("fw-20k"))    # its own range analysis
    assert board_macro(fw, "PWM_ARR") == "2800u"
    assert board_macro(b, "PWM_ARR") == "4200u"                          # 168 MHz / (2 x 20 kHz)
    assert b.bin.read_bytes() != fw.bin.read_bytes()
    img20 = E.ElfImage(b.elf)
    # the compare values are limited in the step (the ISR shell writes them as they are)
    assert 4200 in immediates(img20, "ctrl_step") and 2100 in immediates(img20, "ctrl_step")
    assert 2800 not in immediates(img20, "ctrl_step") | immediates(img20, "ADC_IRQHandler")
    rep = E.firmware_report(b)
    assert rep["isr_fp_instructions"] == [] and rep["soft_double_symbols"] == []
    assert rep["flash_bytes"] < rep["flash_limit"] and rep["unknown"] == []


def test_build_into_a_relative_directory(fw, default_cfg, tmp_path, monkeypatch):
    """`pll-codegen firmware --out out/fw` and the demo pass a relative root; make runs in the
    firmware directory, so the root must be made absolute first (it was not: the demo failed)."""
    monkeypatch.chdir(tmp_path)
    b = build_firmware(default_cfg, root=Path("out") / "fw")
    assert b.root.is_absolute() and b.root == tmp_path / "out" / "fw"
    assert b.elf.is_file() and b.bin.read_bytes() == fw.bin.read_bytes()


def refused(field: str, fn, *args, **kwargs) -> str:
    with pytest.raises(ConfigError) as ei:
        fn(*args, **kwargs)
    assert ei.value.field == field
    assert str(ei.value).startswith(f"{field} = ")
    return str(ei.value)


def test_dead_time_above_the_encodable_range_is_refused(default_cfg, build_board_variant):
    cfg = with_overrides(default_cfg, board={"dead_time_ns": 7000.0})  # the schema accepts it
    msg = refused("board.dead_time_ns", build_board_variant, cfg)
    assert "above the largest encodable dead time 6000 ns" in msg


def test_pwm_frequency_the_timer_cannot_reach_is_refused(default_cfg, build_board_variant):
    # ARR 420 gives 200 kHz, ARR 421 199.525 kHz: 199.762 kHz is 0.12 % from either.
    cfg = with_overrides(default_cfg, converter={"f_pwm_hz": 199762.0})
    msg = refused("converter.f_pwm_hz", build_board_variant, cfg)
    assert "not reachable within 0.1 %" in msg and "ARR 420 -> 200000.0 Hz" in msg


def test_pwm_frequency_out_of_range_is_refused(default_cfg):
    msg = refused("converter.f_pwm_hz", with_overrides, default_cfg, converter={"f_pwm_hz": 1234567})
    assert msg == "converter.f_pwm_hz = 1234567.0: must be <= 200000.0 [Hz]"


def test_cli_firmware_refuses_with_the_field_named(tmp_path, capsys):
    from pll_codegen.cli import main
    toml = tmp_path / "bad.toml"
    toml.write_text("[converter]\nf_pwm_hz = 1234567\n")
    assert main(["firmware", "--config", str(toml), "--out", str(tmp_path / "fw")]) == 2
    assert "converter.f_pwm_hz = 1234567.0" in capsys.readouterr().err


# --- the analysis itself, on a probe with known properties -----------------------------------

PROBE_C = r"""
typedef int (*op_t)(int);
volatile float vf;
volatile double vd;
volatile int vi;

__attribute__((noinline)) int leaf(int x) { return x * 3 + vi; }
__attribute__((noinline)) int uses_float(int x) { vf = vf * (float)x + 1.5f; return x; }
__attribute__((noinline)) int uses_double(int x) { vd = vd * 2.5 + x; return x; }
__attribute__((noinline)) int tail(int x) { return leaf(x + vi); }
__attribute__((noinline)) int indirect(op_t f, int x) { return f(x) + vi; }
__attribute__((noinline)) int recurse(int n) { return n <= 0 ? 0 : recurse(n - vi) * vi + recurse(n - 2); }
__attribute__((noinline)) int big_frame(int i)
{
    volatile int a[64];
    a[i & 63] = i;
    return a[(i + 1) & 63] + leaf(i);
}
void _start(void)
{
    vi = indirect(leaf, tail(uses_float(uses_double(recurse(big_frame(vi))))));
    for (;;) {
    }
}
"""


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    d = tmp_path_factory.mktemp("probe")
    (d / "probe.c").write_text(PROBE_C)
    subprocess.run(["arm-none-eabi-gcc", *ARCH, "-O2", "-fstack-usage", "-c", "probe.c", "-o", "probe.o"],
                   cwd=d, check=True)
    subprocess.run(["arm-none-eabi-gcc", *ARCH, "-nostdlib", "-Wl,-e,_start", "probe.o", "-lgcc",
                    "-o", "probe.elf"], cwd=d, check=True)
    return E.ElfImage(d / "probe.elf")


def test_probe_fp_scan(probe):
    assert probe.fp_instructions(["uses_float"])                         # vldr, vfma.f32 ...
    assert probe.fp_instructions(["leaf", "tail", "big_frame"]) == []


def test_probe_soft_double(probe):
    sd = probe.soft_double()
    assert "__aeabi_dmul" in sd["symbols"]
    assert {c for c, _, _ in sd["calls"]} >= {"uses_double"}
    assert probe.fp_instructions(["uses_double"]) == []                  # no VFP for doubles on FPv4-SP


def test_probe_call_graph_tail_and_indirect_calls(probe):
    assert [(e.callee, e.kind) for e in probe.edges(probe.function("tail"))] == [("leaf", "tail")]
    g = probe.call_graph("indirect")
    assert [e.kind for e in g.unknown] == ["indirect"]
    s = E.worst_case_stack(probe, "indirect")
    assert s.bytes is None and "indirect" in s.unknown[0]


def test_probe_stack_recursion_and_frames(probe):
    s = E.worst_case_stack(probe, "recurse")
    assert s.bytes is None and s.recursion == [["recurse", "recurse"]]
    s = E.worst_case_stack(probe, "big_frame")
    assert s.bytes == 264 + 0 and s.path == ["big_frame", "leaf"]      # push {lr} + sub sp, #260
    assert s.frames["big_frame"].source == ".su static"
    s = E.worst_case_stack(probe, "uses_double")                         # libgcc: no .su
    assert s.bytes is not None and s.frames["__aeabi_dmul"].source == "disassembly"
