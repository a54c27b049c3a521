"""The firmware's register header against ST's SVD (cmsis-svd 0.4: STM32F40x.svd v1.5).

Every ``#define`` in ``firmware_stm32f407/include/stm32f407_regs.h`` must be either
checked here (base address, register address, bit position, field shift/mask, a named
value inside its field, an interrupt number) or listed in ``NOT_IN_SVD`` (Cortex-M core
registers, which the SVD does not describe). A macro the checker cannot map fails the
test, so a new definition cannot slip in unchecked. The vector table in ``startup.c``
is checked against the SVD's interrupt numbers too.
"""
from __future__ import annotations

import importlib.util
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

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
}
BASES = {"IWDG_BASE": "IWDG", "TIM1_BASE": "TIM1", "ADC1_BASE": "ADC1", "ADC2_BASE": "ADC2",
         "ADC3_BASE": "ADC3", "ADC_COMMON_BASE": "C_ADC", "GPIOA_BASE": "GPIOA",
         "RCC_BASE": "RCC", "FLASH_R_BASE": "FLASH", "DBGMCU_BASE": "DBG", "NVIC_BASE": "NVIC"}
IRQS = {"ADC_IRQn": "ADC_IRQ", "TIM1_BRK_TIM9_IRQn": "TIM1_BRK_TIM9_IRQ"}
# Spellings where the SVD differs from RM0090 (header follows RM0090).
REG_ALIASES = {("TIM1", "CCMR1"): "CCMR1_Output", ("TIM1", "CCMR2"): "CCMR2_Output"}
FIELD_ALIASES = {("C_ADC", "CCR", "MULTI"): "MULT",
                 ("DBG", "DBGMCU_APB1_FZ", "DBG_IWDG_STOP"): "DBG_IWDEG_STOP"}
# Unshifted field values -> (peripheral, register, field) whose width they must fit.
VALUE_FIELDS = {"GPIO_MODE_": ("GPIOA", "MODER", "MODER0"),
                "GPIO_OSPEED_": ("GPIOA", "OSPEEDR", "OSPEEDR0"),
                "GPIO_PUPD_": ("GPIOA", "PUPDR", "PUPDR0"),
                "GPIO_AF": ("GPIOA", "AFRL", "AFRL0")}
NOT_IN_SVD = {"STM32F407_REGS_H", "MMIO32", "MMIO8", "SCB_CPACR", "SCB_CPACR_CP10_FULL",
              "SCB_CPACR_CP11_FULL", "DEMCR", "DEMCR_TRCENA", "DWT_CTRL",
              "DWT_CTRL_CYCCNTENA", "DWT_CYCCNT"}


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

DEF = re.compile(r"^\s*#define\s+(\w+)(\(([\w\s,]*)\))?\s*(.*?)\s*$")


def parse_header(text: str) -> dict:
    """name -> (params or None, body), comments removed."""
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    out = {}
    for line in text.splitlines():
        m = DEF.match(line)
        if m:
            params = tuple(p.strip() for p in m.group(3).split(",")) if m.group(2) else None
            out[m.group(1)] = (params, m.group(4))
    return out


def evaluate(expr: str, macros: dict, args: dict | None = None) -> int:
    """Evaluate a constant C expression, expanding object-like macros."""
    expr = re.sub(r"\b(0[xX][0-9A-Fa-f]+|\d+)[uU]\b", r"\1", expr)
    for k, v in (args or {}).items():
        expr = re.sub(rf"\b{k}\b", f"({v})", expr)

    def sub(m):
        name = m.group(0)
        if name in macros and macros[name][0] is None:
            return f"({evaluate(macros[name][1], macros)})"
        raise KeyError(name)
    expr = re.sub(r"\b[A-Za-z_]\w*\b", sub, expr)
    return int(eval(expr, {"__builtins__": {}}))  # noqa: S307 - digits and operators only


MMIO = re.compile(r"^MMIO(?:32|8)\((.*)\)$")


def mmio_address(body: str, macros: dict, args: dict | None = None) -> int:
    m = MMIO.match(body)
    assert m, body
    return evaluate(m.group(1), macros, args)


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
