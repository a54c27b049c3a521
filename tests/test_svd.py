"""The firmware's register header, and the PIL's register map taken from it, against ST's SVD
(cmsis-svd 0.4: STM32F40x.svd v1.5).

Every ``#define`` in ``firmware_stm32f407/include/stm32f407_regs.h`` must be either
checked here (base address, register address, bit position, field shift/mask, a named
value inside its field, an interrupt number) or listed in ``NOT_IN_SVD`` (Cortex-M core
registers, which the SVD does not describe). A macro the checker cannot map fails the
test, so a new definition cannot slip in unchecked. The vector table in ``startup.c``
is checked against the SVD's interrupt numbers too, and so is every register address,
bit and interrupt number the PIL's register model (``host_sim.pil.regs``) derives from
the header.
"""
from __future__ import annotations

import importlib.util
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pll_codegen.reg_header import evaluate, mmio_address, parse_header

FW = Path(__file__).resolve().parent.parent / "firmware_stm32f407"
HEADER = FW / "include" / "stm32f407_regs.h"
STARTUP = FW / "src" / "startup.c"

# Header group prefix -> (SVD peripherals searched for registers, SVD register name prefix).
GROUPS = {
    "RCC": (("RCC",), ""),
    "FLASH": (("FLASH",), ""),
    "DBGMCU": (("DBG",), "DBGMCU_"),
    "GPIO": (("GPIOA",), ""),
    "TIM": (("TIM1",), ""),
    "ADC": (("ADC1", "C_ADC"), ""),    # ADC_CSR/CCR/CDR are the common registers
    "IWDG": (("IWDG",), ""),
    "PWR": (("PWR",), ""),
    "USART": (("USART1",), ""),
    "DMA": (("DMA2",), ""),
}
BASES = {"IWDG_BASE": "IWDG", "TIM1_BASE": "TIM1", "ADC1_BASE": "ADC1", "ADC2_BASE": "ADC2",
         "ADC3_BASE": "ADC3", "ADC_COMMON_BASE": "C_ADC", "GPIOA_BASE": "GPIOA",
         "RCC_BASE": "RCC", "FLASH_R_BASE": "FLASH", "DBGMCU_BASE": "DBG", "NVIC_BASE": "NVIC",
         "PWR_BASE": "PWR", "USART1_BASE": "USART1", "USART2_BASE": "USART2", "USART3_BASE": "USART3",
         "USART6_BASE": "USART6", "DMA1_BASE": "DMA1", "DMA2_BASE": "DMA2"}
IRQS = {"ADC_IRQn": "ADC_IRQ", "TIM1_BRK_TIM9_IRQn": "TIM1_BRK_TIM9_IRQ"}
# Spellings where the SVD differs from RM0090 (header follows RM0090).
REG_ALIASES = {("TIM1", "CCMR1"): "CCMR1_Output", ("TIM1", "CCMR2"): "CCMR2_Output"}
FIELD_ALIASES = {("C_ADC", "CCR", "MULTI"): "MULT",
                 ("RCC", "CSR", "PINRSTF"): "PADRSTF", ("RCC", "CSR", "IWDGRSTF"): "WDGRSTF",
                 ("DBG", "DBGMCU_APB1_FZ", "DBG_IWDG_STOP"): "DBG_IWDEG_STOP"}
# Unshifted field values -> (peripheral, register, field) whose width they must fit.
VALUE_FIELDS = {"GPIO_MODE_": ("GPIOA", "MODER", "MODER0"),
                "GPIO_OSPEED_": ("GPIOA", "OSPEEDR", "OSPEEDR0"),
                "GPIO_PUPD_": ("GPIOA", "PUPDR", "PUPDR0"),
                "GPIO_AF": ("GPIOA", "AFRL", "AFRL0")}
NOT_IN_SVD = {"STM32F407_REGS_H", "MMIO32", "MMIO8", "SCB_CPACR", "SCB_CPACR_CP10_FULL",
              "SCB_CPACR_CP11_FULL", "DEMCR", "DEMCR_TRCENA", "DWT_CTRL",
              "DWT_CTRL_CYCCNTENA", "DWT_CYCCNT",
              # the Cortex-M4 SCB (ARMv7-M ARM B3.2.6); the backup SRAM is memory, not a peripheral
              # of the SVD (RM0090 2.3 memory map: 0x4002 4000 - 0x4002 4FFF)
              "SCB_AIRCR", "SCB_AIRCR_VECTKEY", "SCB_AIRCR_SYSRESETREQ", "BKPSRAM_BASE",
              # ARMv7-M ARM B3.2.4 (ICSR: PENDSVSET bit 28) and B3.2.12 (SHPR3: PRI_14, PendSV, bits 23:16)
              "SCB_ICSR", "SCB_ICSR_PENDSVSET", "SCB_SHPR3", "SCB_SHPR3_PRI_14_SHIFT"}


# --- SVD ------------------------------------------------------------------------------

def _svd_path() -> Path:
    spec = importlib.util.find_spec("cmsis_svd")
    if spec is None or spec.origin is None:
        pytest.skip("cmsis-svd is not installed (pip install cmsis-svd==0.4): no SVD to check against")
    path = Path(spec.origin).parent / "data" / "STMicro" / "STM32F40x.svd"
    if not path.exists():
        pytest.skip(f"this cmsis-svd ships no {path.name} (only 0.4 has the STM32 data)")
    return path


def _int(text: str) -> int:
    return int(text.strip().lower(), 0)


def _merge_split_fields(fields: dict) -> None:
    """The SVD splits some RCC fields into single bits (PLLM0..PLLM5): add PLLM itself."""
    groups: dict[str, list] = {}
    for name, (off, width) in fields.items():
        m = re.fullmatch(r"([A-Z_]*[A-Z])(\d+)", name)
        if m and width == 1:
            groups.setdefault(m.group(1), []).append((int(m.group(2)), off))
    for prefix, bits in groups.items():
        bits.sort()
        if prefix in fields or [k for k, _ in bits] != list(range(len(bits))):
            continue
        if all(off == bits[0][1] + k for k, off in bits):
            fields[prefix] = (bits[0][1], len(bits))


def load_svd(path: Path) -> dict:
    root = ET.parse(path).getroot()
    periph = {}
    for p in root.iter("peripheral"):
        regs = {}
        for r in p.iter("register"):
            fields = {f.findtext("name"): (_int(f.findtext("bitOffset")), _int(f.findtext("bitWidth")))
                      for f in r.iter("field")}
            _merge_split_fields(fields)
            regs[r.findtext("name")] = (_int(r.findtext("addressOffset")), fields)
        periph[p.findtext("name")] = {
            "base": _int(p.findtext("baseAddress")), "regs": regs, "derived": p.get("derivedFrom"),
            "irqs": {i.findtext("name"): _int(i.findtext("value")) for i in p.findall("interrupt")}}
    for p in periph.values():
        if p["derived"] and not p["regs"]:
            p["regs"] = periph[p["derived"]]["regs"]
    return periph


@pytest.fixture(scope="module")
def svd():
    return load_svd(_svd_path())


# --- header ---------------------------------------------------------------------------

# The parser (parse_header, evaluate, mmio_address) is the package's, pll_codegen.reg_header:
# the PIL's register model reads the header with it too.


# --- the checker ----------------------------------------------------------------------

class Checker:
    def __init__(self, svd: dict, macros: dict):
        self.svd, self.macros = svd, macros
        self.errors: list[str] = []
        self.checked: list[str] = []

    def expect(self, name: str, got: int, want: int, what: str) -> None:
        if got != want:
            self.errors.append(f"{name}: {what}: header 0x{got:X}, SVD 0x{want:X}")
        else:
            self.checked.append(name)

    def register(self, group: str, rest: str):
        """(peripheral, SVD register name, header register name, remainder) or None."""
        periphs, prefix = GROUPS[group]
        best = None
        for p in periphs:
            for svd_name in self.svd[p]["regs"]:
                if svd_name.endswith("_Input") or not svd_name.startswith(prefix):
                    continue
                hname = svd_name[len(prefix):].removesuffix("_Output")
                if rest == hname or rest.startswith(hname + "_"):
                    if best is None or len(hname) > len(best[2]):
                        best = (p, svd_name, hname, rest[len(hname) + 1:])
        return best

    def field(self, periph: str, reg: str, part: str):
        """(field name, offset, width, suffix after the field) or None."""
        fields = self.svd[periph]["regs"][reg][1]
        names = {f: f for f in fields}            # header spelling -> SVD spelling
        names.update({a: f for (p, r, a), f in FIELD_ALIASES.items() if (p, r) == (periph, reg)})
        best = None
        for hname, fname in names.items():
            if fname in fields and (part == hname or part.startswith(hname + "_")):
                if best is None or len(hname) > len(best[0]):
                    best = (hname, *fields[fname], part[len(hname) + 1:])
        return best

    def check(self, name: str) -> None:
        params, body = self.macros[name]
        if name in NOT_IN_SVD:
            return
        if name in BASES:
            return self.expect(name, evaluate(body, self.macros), self.svd[BASES[name]]["base"], "base")
        if name in IRQS:
            irq = next(p["irqs"][IRQS[name]] for p in self.svd.values() if IRQS[name] in p["irqs"])
            return self.expect(name, evaluate(body, self.macros), irq, "IRQ number")
        if params is not None:
            return self.check_function(name, params, body)
        for prefix, (p, r, f) in VALUE_FIELDS.items():
            if name.startswith(prefix):
                width = self.svd[p]["regs"][r][1][f][1]
                value = evaluate(body, self.macros)
                return self.expect(name, value >> width, 0, f"value does not fit {r}.{f}")
        group = max((g for g in GROUPS if name.startswith(g + "_")), key=len, default=None)
        hit = group and self.register(group, name[len(group) + 1:])
        if not hit:
            self.errors.append(f"{name}: not mapped to the SVD (add it to the checker)")
            return
        periph, reg, _, part = hit
        offset, _ = self.svd[periph]["regs"][reg]
        if not part:   # a fixed register macro
            want = self.svd[periph]["base"] + offset
            return self.expect(name, mmio_address(body, self.macros), want, f"address of {periph}.{reg}")
        f = self.field(periph, reg, part)
        if f is None:
            self.errors.append(f"{name}: no field {part!r} in {periph}.{reg}")
            return
        fname, off, width, suffix = f
        mask = ((1 << width) - 1) << off
        value = evaluate(body, self.macros)
        if suffix == "SHIFT":
            self.expect(name, value, off, f"{reg}.{fname} offset")
        elif suffix == "MASK" or (suffix == "" and width > 1):
            self.expect(name, value, mask, f"{reg}.{fname} mask")
        elif suffix == "":
            self.expect(name, value, mask, f"{reg}.{fname} bit")
        else:          # a named value of the field
            self.expect(name, value & ~mask, 0, f"value outside {reg}.{fname}")

    def check_function(self, name: str, params: tuple, body: str) -> None:
        svd, m = self.svd, self.macros
        if name == "GPIO_PORT_BASE":
            for n, port in enumerate("ABCDEFGHI"):
                self.expect(f"{name}({n})", evaluate(body, m, {"n": n}), svd[f"GPIO{port}"]["base"], "base")
            return
        if name == "NVIC_ISER":
            for n in range(3):
                want = svd["NVIC"]["base"] + svd["NVIC"]["regs"][f"ISER{n}"][0]
                self.expect(f"{name}({n})", mmio_address(body, m, {"n": n}), want, "address")
            return
        if name == "NVIC_IPR":
            for irq in (0, 5, 18, 24, 59):
                reg_off, fields = svd["NVIC"]["regs"][f"IPR{irq // 4}"]
                byte = fields[f"IPR_N{irq % 4}"][0] // 8
                want = svd["NVIC"]["base"] + reg_off + byte
                self.expect(f"{name}({irq})", mmio_address(body, m, {"irq": irq}), want, "byte address")
            return
        if name == "ADC_JDR":
            for n in range(1, 5):
                got = mmio_address(body, m, {"base": 0, "n": n})
                self.expect(f"{name}({n})", got, svd["ADC1"]["regs"][f"JDR{n}"][0], "offset")
            return
        if name in ("DMA_SCR", "DMA_SNDTR", "DMA_SPAR", "DMA_SM0AR"):   # stream n's register
            reg = name[len("DMA_S"):]
            for n in range(8):
                got = mmio_address(body, m, {"base": 0, "n": n})
                self.expect(f"{name}({n})", got, svd["DMA2"]["regs"][f"S{n}{reg}"][0], "offset")
            return
        group = max((g for g in GROUPS if name.startswith(g + "_")), key=len, default=None)
        hit = group and self.register(group, name[len(group) + 1:])
        if not hit:
            self.errors.append(f"{name}(...): not mapped to the SVD (add it to the checker)")
            return
        periph, reg, _, part = hit
        if params == ("base",) and not part:   # register macro taking the base address
            got = mmio_address(body, m, {"base": 0})
            return self.expect(f"{name}(base)", got, svd[periph]["regs"][reg][0], f"offset of {reg}")
        fname = part.removesuffix("_SHIFT")
        if params == ("n",) and part.endswith("_SHIFT"):  # per-pin field: FIELDn
            fields = svd[periph]["regs"][reg][1]
            pins = [n for n in range(16) if f"{fname}{n}" in fields]
            assert pins, name
            for n in pins:
                self.expect(f"{name}({n})", evaluate(body, m, {"n": n}), fields[f"{fname}{n}"][0],
                            f"{reg}.{fname}{n} offset")
            return
        self.errors.append(f"{name}({', '.join(params)}): not mapped to the SVD")


@pytest.fixture(scope="module")
def header():
    return parse_header(HEADER.read_text())


def test_register_header_matches_svd(svd, header):
    c = Checker(svd, header)
    for name in header:
        c.check(name)
    assert not c.errors, "\n".join(c.errors)
    # guard against a checker that silently checks nothing
    assert len(c.checked) > 150
    assert {"TIM_BDTR_MOE", "ADC_CR2_JEXTSEL_SHIFT", "RCC_PLLCFGR_PLLQ_SHIFT", "TIM1_BASE",
            "ADC_CCR_MULTI_TRIPLE_INJ", "DBGMCU_APB1_FZ_DBG_IWDG_STOP"} <= set(c.checked)


@pytest.mark.parametrize("bad, needle", [
    ("#define TIM_BDTR_MOE (1u << 14)", "TIM_BDTR_MOE"),
    ("#define TIM_CCR2(base) MMIO32((base) + 0x3Cu)", "TIM_CCR2(base)"),
    ("#define ADC_CR2_JEXTEN_SHIFT 21u", "ADC_CR2_JEXTEN_SHIFT"),
    ("#define RCC_PLLCFGR_PLLQ_MASK (0x7u << RCC_PLLCFGR_PLLQ_SHIFT)", "RCC_PLLCFGR_PLLQ_MASK"),
    ("#define TIM1_BASE 0x40010400u", "TIM1_BASE"),
    ("#define ADC_IRQn 19u", "ADC_IRQn"),
    ("#define TIM_CR1_FOO (1u << 3)", "TIM_CR1_FOO"),
])
def test_checker_catches_a_mismatch(svd, bad, needle):
    macros = dict(parse_header(HEADER.read_text()))
    macros.update(parse_header(bad))
    c = Checker(svd, macros)
    for name in macros:
        c.check(name)
    assert any(e.startswith(needle) for e in c.errors), c.errors


def test_vector_table_matches_svd_interrupts(svd):
    text = STARTUP.read_text()
    body = text[text.index("vector_table[16 + 82] = {"):]
    body = body[body.index("{") + 1:body.index("};")]
    entries = [re.sub(r"/\*.*?\*/", "", e).strip() for e in body.split("\n")]
    entries = [e.rstrip(",") for e in entries if e]
    assert len(entries) == 16 + 82
    assert entries[1] == "Reset_Handler"
    irqs = {name: n for p in svd.values() for name, n in p["irqs"].items()}
    assert len(irqs) > 70
    for name, n in irqs.items():
        assert entries[16 + n] == name + "Handler", (n, name, entries[16 + n])


# --- the PIL's register map -------------------------------------------------------------

#: host_sim.pil.regs name prefix -> (SVD peripheral, SVD register name prefix)
PIL_PERIPH = {"RCC": ("RCC", ""), "FLASH": ("FLASH", ""), "IWDG": ("IWDG", ""), "TIM1": ("TIM1", ""),
              "ADC1": ("ADC1", ""), "ADC2": ("ADC2", ""), "ADC3": ("ADC3", ""), "DBGMCU": ("DBG", "DBGMCU_"),
              "PWR": ("PWR", ""), **{f"GPIO{p}": (f"GPIO{p}", "") for p in "ABCDE"}}
#: Cortex-M4 core registers (ARMv7-M ARM: DWT, SCB), not in the SVD
PIL_CORE = {"DWT_CYCCNT": 0xE000_1004, "SCB_CPACR": 0xE000_ED88, "SCB_ICSR": 0xE000_ED04}
#: host_sim.pil.regs bit constant -> (SVD peripheral, register, field)
PIL_BITS = {"ADC_SR_JEOC": ("ADC1", "SR", "JEOC"), "ADC_SR_JSTRT": ("ADC1", "SR", "JSTRT"),
            "TIM_SR_BIF": ("TIM1", "SR", "BIF"), "TIM_DIER_BIE": ("TIM1", "DIER", "BIE"),
            "TIM_BDTR_MOE": ("TIM1", "BDTR", "MOE"), "RCC_CR_HSEON": ("RCC", "CR", "HSEON"),
            "RCC_CR_HSERDY": ("RCC", "CR", "HSERDY"), "RCC_CR_PLLON": ("RCC", "CR", "PLLON"),
            "RCC_CR_PLLRDY": ("RCC", "CR", "PLLRDY"), "RCC_CFGR_SW_MASK": ("RCC", "CFGR", "SW"),
            "RCC_CFGR_SWS_MASK": ("RCC", "CFGR", "SWS")}


def test_pil_register_map_matches_svd(svd):
    """Every register address the PIL models (host_sim.pil.regs.ADDRESSES, read from the
    firmware's header), its bits and interrupt numbers are the SVD's."""
    from host_sim.pil import regs
    from pll_codegen.reg_header import header_path
    assert header_path().read_text() == HEADER.read_text(), "the PIL must read the header the firmware compiles"
    errors, checked = [], []
    for name, addr in regs.ADDRESSES.items():
        if name in PIL_CORE:
            want = PIL_CORE[name]
        else:
            group, _, reg = name.partition("_")
            if group not in PIL_PERIPH:
                errors.append(f"{name}: not mapped to the SVD (add it to PIL_PERIPH)")
                continue
            periph, prefix = PIL_PERIPH[group]
            regs_svd = svd[periph]["regs"]
            if prefix + reg not in regs_svd:
                errors.append(f"{name}: no register {prefix + reg} in {periph}")
                continue
            want = svd[periph]["base"] + regs_svd[prefix + reg][0]
        if addr != want:
            errors.append(f"{name}: PIL 0x{addr:08X}, SVD 0x{want:08X}")
        checked.append(name)
    for name, (periph, reg, fld) in PIL_BITS.items():
        off, width = svd[periph]["regs"][reg][1][fld]
        if getattr(regs, name) != ((1 << width) - 1) << off:
            errors.append(f"{name}: PIL 0x{getattr(regs, name):X}, SVD {reg}.{fld} at {off}, {width} bits")
    irqs = {n: v for p in svd.values() for n, v in p["irqs"].items()}
    for name, svd_name in (("ADC_IRQ", "ADC_IRQ"), ("BREAK_IRQ", "TIM1_BRK_TIM9_IRQ")):
        if getattr(regs, name) != irqs[svd_name]:
            errors.append(f"{name}: PIL {getattr(regs, name)}, SVD {irqs[svd_name]}")
    assert regs.ADC_BASES == tuple(svd[f"ADC{k}"]["base"] for k in (1, 2, 3))
    assert regs.TIM1 == svd["TIM1"]["base"]
    assert regs.IDCODE_VALUE & 0xFFF == 0x413 and regs.IDCODE_VALUE >> 16 == 0x1001   # STM32F407, revision Z
    assert not errors, "\n".join(errors)
    assert len(checked) == len(regs.ADDRESSES) > 20


def test_pil_register_map_check_catches_a_mismatch(svd, monkeypatch):
    """The check above is not a silent pass: a wrong address fails it."""
    from host_sim.pil import regs
    monkeypatch.setitem(regs.ADDRESSES, "TIM1_SR", regs.TIM1_SR + 4)
    with pytest.raises(AssertionError, match="TIM1_SR"):
        test_pil_register_map_matches_svd(svd)


def test_link_usart_table_matches_svd(svd):
    """board.USARTS (the operator link's USART: base, interrupt, RCC enable bit) against the SVD."""
    from pll_codegen.board import USARTS
    irqs = {name: v for p in svd.values() for name, v in p["irqs"].items()}
    rcc = svd["RCC"]["regs"]
    for name, (base, irq, apb, bit, _af, _tx, _rx) in USARTS.items():
        assert svd[name]["base"] == base, name
        assert irqs[f"{name}_IRQ"] == irq, name
        assert rcc[f"APB{apb}ENR"][1][f"{name}EN"] == (bit, 1), name
