"""The protection at its thresholds in PIL-ISR: the firmware image booted from its reset
vector on the emulated Cortex-M4, fed through its ADC registers, on the synthetic grid of
``host_sim.synthetic``. Each case runs in SIL too: the firmware trips in the same sample,
with the same fault word (the C is the same; the test is that the ISR's shell, the enable
pin, the Vdc rank and the backup record leave it so), and each trip a little beyond its
threshold trips within its clearing time while a little inside it does not."""
from __future__ import annotations

import pytest

from host_sim.pil import pil_missing
from host_sim.synthetic import Bench, stage_bench
from pll_codegen.config import Config, grid_code_values, with_overrides

MISSING = pil_missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"PIL not available: {MISSING}")

#: as tests/test_protection.py: the stage-1 clearing times cut to 0.3 s
CFG = with_overrides(Config(), protection={f"{st}_s": 0.3 for st in ("ov1", "uv1", "of1", "uf1")})
NAME = {"ov": "grid_overvoltage", "uv": "grid_undervoltage", "of": "overfrequency", "uf": "underfrequency"}


@pytest.fixture(scope="module")
def pil():
    from host_sim.pil import PilStep
    return PilStep(CFG, "isr", count=False, measure_stack=False)


def _both(pil, run):
    """``run(impl)`` on the SIL and on a freshly powered-up PIL-ISR image: both results."""
    pil.reset()
    return run(None), run(pil)


@pytest.mark.parametrize("stage, beyond", [("ov2", True), ("ov2", False), ("uv2", True), ("uv1", True),
                                           ("of2", True), ("of2", False), ("uf2", True), ("uf1", False)])
def test_grid_code_stage_in_pil(pil, stage, beyond):
    clear = grid_code_values(CFG)[stage + "_s"]
    sil, isr = _both(pil, lambda impl: stage_bench(CFG, stage, beyond, impl).trip_time(clear + 0.1))
    assert isr == sil
    t, names = isr
    if beyond:
        assert names == [NAME[stage[:2]]] and t <= clear, (t, names)
    else:
        assert t is None, names


def test_rocof_in_pil(pil):
    gc = grid_code_values(CFG)
    window = CFG.protection.rocof_window_s

    def run(impl):
        b = Bench(CFG, impl)
        b.to_run()
        b.rocof = -1.15 * gc["rocof_hz_s"]
        return b.trip_time(gc["rocof_s"] + 2 * window)

    sil, isr = _both(pil, run)
    assert isr == sil and isr[1] == ["rocof"], (sil, isr)


@pytest.mark.parametrize("what, k, fault", [
    ("vdc", 1.02 * CFG.protection.vdc_max_v, ["dc_overvoltage"]),
    ("vdc", 0.98 * CFG.protection.vdc_min_v, ["dc_undervoltage"]),
    ("vdc", 1.02 * CFG.protection.vdc_min_v, []),
    ("ig", 1.03, ["grid_overcurrent"]),
    ("ig", 0.97, []),
    ("i_zero", 1.03, ["overcurrent"]),
    ("i_zero", 0.97, []),
    ("i_sum", 1.2, ["current_sum"]),
])
def test_plant_side_trips_in_pil(pil, what, k, fault):
    p = CFG.protection

    def run(impl):
        b = Bench(CFG, impl)
        if what == "i_zero":
            b.i_abc = (0.3, 0.0, 0.0)             # calibrated away in INIT
        b.to_run()
        if what == "vdc":
            b.vdc = k
        elif what == "ig":
            x = k * p.ig_trip_a
            b.ig_abc = (x, -x / 2, -x / 2)
        elif what == "i_zero":
            x = k * p.i_trip_a
            b.i_abc = (0.3 + x, -x / 2, -x / 2)
        else:
            b.i_abc = (k * p.i_sum_a, 0.0, 0.0)  # the sum of the three is the first's
        return b.trip_time(p.i_sum_s + 0.01)

    sil, isr = _both(pil, run)
    assert isr == sil, (sil, isr)
    assert isr[1] == fault, isr


@pytest.mark.parametrize("k, fault", [(1.1, ["sensor_offset"]), (0.9, [])])
def test_calibration_window_in_pil(pil, k, fault):
    def run(impl):
        b = Bench(CFG, impl)
        b.i_abc = (k * CFG.protection.offset_window_lsb * b.facts.current_chain.phys_per_lsb, 0.0, 0.0)
        return b.trip_time(CFG.startup.init_s + 0.005)

    sil, isr = _both(pil, run)
    assert isr == sil and isr[1] == fault, (sil, isr)
