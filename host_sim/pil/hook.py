"""The compiled block hook of the PIL's cost accounting (host C through cffi).

The C is ``pil_hook.c`` beside this module, its declarations ``pil_hook.h`` (also the
cffi declaration, without its preprocessor lines); both ship with the package.
:func:`native` builds them with the host compiler (cached by
:func:`host_sim.cbuild.build_cffi`); :class:`host_sim.pil.machine.PilStep` fills the
tables of ``pil_acct_t`` and registers the hook with ``uc_hook_add`` directly.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["native", "hook_dir", "HOOK_SOURCE", "HOOK_HEADER"]

HOOK_SOURCE = "pil_hook.c"
HOOK_HEADER = "pil_hook.h"


def hook_dir() -> Path:
    """The folder of ``pil_hook.c`` and ``pil_hook.h`` (package data of ``host_sim.pil``)."""
    return Path(str(resources.files("host_sim.pil")))


def cdef() -> str:
    """The cffi declarations: ``pil_hook.h`` without its preprocessor lines."""
    text = (hook_dir() / HOOK_HEADER).read_text(encoding="utf-8")
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#")) + "\n"


def native():
    """(ffi, lib) of the compiled accounting; raises when it cannot be built here."""
    from host_sim.cbuild import build_cffi
    d = hook_dir()
    return build_cffi(cdef(), (d / HOOK_SOURCE).read_text(encoding="utf-8"), name="pil_acct",
                      include_dirs=[d], extra_compile_args=["-O2", "-std=c99"])
