"""The integer step, written once (pll_codegen/integer_step.py): the printer and the loader.

- the step's arithmetic lives in one file: the controller template lays out the printed text,
  the golden model's module holds no arithmetic;
- the printer refuses what it cannot print faithfully, naming the line;
- the printed C compiles under every combination of the configuration switches;
- the golden model on the checked mirrors (every primitive's arguments checked against
  their C types) equals the fast one, from random states and along a noisy trajectory.
"""
from __future__ import annotations

import itertools
import random
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pll_codegen import abi, cprinter
from pll_codegen.config import load_config
from pll_codegen.emit import render_sources, runtime_dir
from pll_codegen.fixed_model import FixedController
from pll_codegen.model import FLAG_ENABLE
from pll_codegen.quantise import params_for

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def params():
    return params_for(load_config())


def test_the_step_exists_in_one_place():
    tpl = (ROOT / "templates" / "pllc_controller.c.jinja").read_text()
    code = [ln for ln in tpl.splitlines() if ln and not ln.lstrip().startswith(("/*", "*", "#include", "{{"))]
    assert code == [], code                        # no C of its own: only the printed step
    assert "{{ step_c }}" in tpl
    model = (ROOT / "pll_codegen" / "fixed_model.py").read_text()
    for op in ("mulhr", "sat32", "rshr", "mulc", ">>", "<<"):
        assert op not in model, f"fixed_model.py computes ({op}): the step belongs in integer_step.py"


def test_printed_c_is_the_generated_controller(params):
    text = render_sources(load_config(), params)["pllc_controller.c"]
    assert cprinter.print_c() in text
    for fn in ("void ctrl_step(", "void ctrl_init(", "void ctrl_set_reference(", "static void reset_observer("):
        assert fn in text


BAD = [
    ("while x:\n        pass", "While is not in the language"),
    ("y = 1 < x < 3", "chained comparisons"),
    ("if x > 0:\n        z = 1\n    y = z", "z is not declared here"),
    ("y = x ** 2", "operator Pow"),
    ("y = nosuch(x)", "unknown function nosuch"),
    ("y = park(x, x, x)", "park returns a tuple"),
    ("for k in range(3, 4):\n        pass", "loops are"),
]


@pytest.mark.parametrize("body,msg", BAD, ids=[m for _, m in BAD])
def test_printer_refuses_with_the_line(body, msg):
    src = cprinter.step_source() + f"\n\ndef probe_(x: i32) -> i32:\n    {body}\n    return x\n"
    line = src.count("\n", 0, src.index("def probe_")) + 2
    with pytest.raises(cprinter.StepSyntaxError, match=re.escape(msg)) as e:
        cprinter._Printer(src, reset_from=10 ** 9).run()
    cited = int(re.match(r"integer_step.py:(\d+): ", str(e.value)).group(1))
    assert line <= cited < line + body.count("\n") + 1, (cited, line)       # a line of the probe


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no host C compiler")
def test_printed_c_compiles_under_every_switch_combination(params, tmp_path):
    files = render_sources(load_config(), params)
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    base = files["pllc_params.h"]
    switches = sorted(cprinter.SWITCHES)

    def compile_with(sw_values):
        text = base
        for sw, v in sw_values.items():
            text, n = re.subn(rf"(#define PLLC_{sw}\s+)\d+", rf"\g<1>{v}", text)
            assert n == 1, sw
        (tmp_path / "pllc_params.h").write_text(text)
        return subprocess.run(["gcc", "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-I", str(tmp_path),
                               "-I", str(runtime_dir()), "-c", str(tmp_path / "pllc_controller.c"), "-o",
                               str(tmp_path / "x.o")], capture_output=True, text=True)
    n = 0
    for values in itertools.product((0, 1), repeat=len(switches)):
        sw = dict(zip(switches, values))
        # the baselines' detector inputs: one at most, into the SRF detector of a PLL on the PCC
        # voltage (the step's static_assert refuses any other combination)
        if (sw["DDSRF"] and sw["DSOGI"]) or ((sw["ADAPTIVE"] or sw["ATAN"]) and (sw["DDSRF"] or sw["DSOGI"])):
            continue
        # the impedance identification corrects the adaptive observer's estimate (static_assert too)
        if sw["ZG"] and not sw["ADAPTIVE"]:
            continue
        r = compile_with(sw)
        assert r.returncode == 0, (sw, r.stderr[-1500:])
        n += 1
    assert n == 96 + 32          # ZG on: the 32 of the 96 with ADAPTIVE on
    r = compile_with({**dict.fromkeys(switches, 0), "ADAPTIVE": 1, "DSOGI": 1})
    assert r.returncode != 0 and "(PLLC_DDSRF || PLLC_DSOGI)" in r.stderr      # the static_assert


def test_checked_golden_model_equals_fast_along_a_trajectory(params):
    fast, checked = FixedController(params), FixedController(params, checked=True)
    rng = np.random.default_rng(5)
    for k in range(4000):
        ph = 2 * np.pi * 50 * k / 30000.0
        base = [2048 + 900 * np.sin(ph - j * 2 * np.pi / 3) for j in range(3)]
        codes = [tuple(int(np.clip(round(b + rng.normal(0, 4)), 0, 4095)) for b in base) for _ in range(3)]
        flags = FLAG_ENABLE if k else 0             # released first: an enable seen released starts
        assert fast.step(*codes, flags) == checked.step(*codes, flags), k
    assert fast.state_tuple() == checked.state_tuple()
    assert fast.state == 2                          # it reached RUN: every branch of the step ran


def test_checked_golden_model_equals_fast_from_random_states(params):
    """From arbitrary states (extremes included), no primitive sees an argument outside its
    C type: the step's plain sums cannot overflow in C either."""
    rng = random.Random(2)
    for trial in range(300):
        state = []
        for f in abi.STATE:
            for _ in range(f.n):
                if f.ctype in ("pllc_bam32_t", "uint32_t"):
                    state.append(rng.randrange(1 << 32))
                elif f.name == "state":
                    state.append(rng.randrange(len(abi.STATES)))
                else:
                    state.append(rng.choice([rng.randrange(-(1 << 31), 1 << 31), -(1 << 31), (1 << 31) - 1, 0,
                                             rng.randrange(-(1 << 16), 1 << 16)]))
        fast, checked = FixedController(params), FixedController(params, checked=True)
        fast.set_state_tuple(state)
        checked.set_state_tuple(state)
        codes = [tuple(rng.randrange(4096) for _ in range(3)) for _ in range(3)]
        flags = rng.randrange(8)
        vdc = rng.randrange(4096)
        for _ in range(2):
            assert fast.step(*codes, flags, vdc) == checked.step(*codes, flags, vdc), trial
        assert fast.state_tuple() == checked.state_tuple()


def test_state_tuple_round_trip_and_size(params):
    c = FixedController(params)
    t = c.state_tuple()
    assert len(t) == abi.STATE_SIZE
    c.set_state_tuple(range(abi.STATE_SIZE))
    assert c.state_tuple() == tuple(range(abi.STATE_SIZE))
    with pytest.raises(ValueError, match="state tuple of 3 words"):
        c.set_state_tuple((1, 2, 3))


def test_struct_layouts_follow_the_table():
    import struct
    # the layouts the DWARF of the firmware shows (tests/test_pil.py checks them there)
    vals_in = list(range(1, 11)) + [7]
    assert struct.pack(abi.struct_format(abi.INPUT), *vals_in) == struct.pack("<10HI", *vals_in)
    vals_out = [1, 2, 3, 1, 2, 1, 9] + list(range(14))       # ccr, enable, state, observe, fault, telemetry
    assert struct.pack(abi.struct_format(abi.OUTPUT), *vals_out) == struct.pack("<3HBBB3xI14i", *vals_out)
    assert "uint16_t i_abc[3];" in abi.cdef() and "int32_t sync_tries;" in abi.cdef()
