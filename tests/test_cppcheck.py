"""cppcheck over the generated C, the hand-written firmware and the PIL's hook: zero findings.

Two runs over the firmware:

1. the translation units: the generated ``pllc_controller.c`` and every
   ``firmware_stm32f407/src/*.c``, with the include paths of the real build, so
   the headers they include (``board_config.h``, ``pllc_params.h``,
   ``pllc_controller.h``, ``pllc_fixed.h``, ``firmware.h``,
   ``stm32f407_regs.h``) are checked in context, with the configuration's
   values;
2. every header on its own (generated, ``include/``, ``runtime/``), which also
   reaches code no translation unit pulls in.

Suppressions, each needed and nothing more:

* ``missingIncludeSystem``: cppcheck does not see newlib's ``<stdint.h>``;
* ``toomanyconfigs``: an information message (more than 12 ``#if`` combinations in the
  step; the ones that build are those ``pllc_params.h`` sets, which cppcheck checks);
  that is expected, and its own knowledge of the standard types is used;
* ``unusedStructMember`` in run 2 only: a header analysed alone has no users of
  its types (``ctrl_state_t``' members are used in ``pllc_controller.c``, which
  run 1 checks without this suppression);
* inline ``cppcheck-suppress`` comments in the firmware sources, each with its
  reason next to it (configuration fields that are 0 in a register word; one
  false positive of cppcheck 2.10 on two reads of a volatile register).

``--platform=unix32``: the target's data model (ILP32: int, long and pointers
32 bits), so the portability checks judge the code for the Cortex-M4, not the host.

A third run checks the PIL's compiled block hook (``host_sim/pil/pil_hook.c`` with
its header), host code: with the host's data model, ``--platform=unix64`` (LP64).
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from pll_codegen.config import load_config
from pll_codegen.emit import generate

CPPCHECK = shutil.which("cppcheck")
pytestmark = pytest.mark.skipif(CPPCHECK is None, reason="cppcheck not installed (apt-get install cppcheck)")

FW = Path(__file__).resolve().parent.parent / "firmware_stm32f407"
PIL_HOOK = Path(__file__).resolve().parent.parent / "host_sim" / "pil"
TEMPLATE = "{file}:{line}:{column}: {severity}: {id}: {message}"
BASE = [
    "--enable=warning,style,performance,portability",
    "--error-exitcode=1",
    "--inline-suppr",
    "--std=c99",
    "--language=c",
    "--platform={platform}",      # unix32: ILP32, as arm-none-eabi
    "--suppress=missingIncludeSystem",
    "--suppress=toomanyconfigs",  # information only: the step's #if switches are set by pllc_params.h
    "--quiet",
    f"--template={TEMPLATE}",
]


def cppcheck(args: list[str], files: list[Path], platform: str = "unix32") -> tuple[int, list[str]]:
    """Run cppcheck; (exit code, one line per finding)."""
    base = [a.format(platform=platform) if a.startswith("--platform") else a for a in BASE]
    r = subprocess.run([CPPCHECK, *base, *args, *map(str, files)], capture_output=True, text=True)
    findings = [ln for ln in (r.stdout + r.stderr).splitlines() if ": " in ln and ln.strip()]
    return r.returncode, findings


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("generated")
    generate(load_config(), out)
    return out


def includes(generated: Path) -> list[str]:
    return [f"-I{generated}", f"-I{FW / 'include'}", f"-I{FW / 'runtime'}"]


def test_translation_units_have_no_findings(generated):
    files = sorted(generated.glob("*.c")) + sorted((FW / "src").glob("*.c"))
    assert len(files) >= 9
    rc, findings = cppcheck(includes(generated), files)
    assert findings == [] and rc == 0, "\n".join(findings)


def test_headers_alone_have_no_findings(generated):
    files = (sorted(generated.glob("*.h")) + sorted((FW / "include").glob("*.h"))
             + sorted((FW / "runtime").glob("*.h")))
    assert {p.name for p in files} >= {"board_config.h", "pllc_params.h", "pllc_controller.h",
                                       "firmware.h", "stm32f407_regs.h", "pllc_fixed.h"}
    rc, findings = cppcheck(includes(generated) + ["--suppress=unusedStructMember"], files)
    assert findings == [] and rc == 0, "\n".join(findings)


def test_pil_hook_has_no_findings():
    """The PIL's block hook, host C: the translation unit with its header, and the header alone."""
    files = [PIL_HOOK / "pil_hook.c"]
    assert files[0].is_file() and (PIL_HOOK / "pil_hook.h").is_file()
    rc, findings = cppcheck([f"-I{PIL_HOOK}"], files, platform="unix64")
    assert findings == [] and rc == 0, "\n".join(findings)
    rc, findings = cppcheck(["--suppress=unusedStructMember"], [PIL_HOOK / "pil_hook.h"], platform="unix64")
    assert findings == [] and rc == 0, "\n".join(findings)


def test_the_harness_reports_a_finding(tmp_path):
    """A known defect fails the same command: the zero above is not a silent pass."""
    bad = tmp_path / "bad.c"
    bad.write_text("#include <stdint.h>\nint32_t f(void)\n{\n    int32_t a[4] = {0};\n    return a[4];\n}\n")
    rc, findings = cppcheck([], [bad])
    assert rc == 1 and any("arrayIndexOutOfBounds" in f for f in findings), findings
