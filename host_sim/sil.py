"""Software in the loop: the generated C, compiled for the host through cffi.

:func:`build_controller` renders the sources for a configuration into a
folder of the build cache, compiles them (API mode, ``-O2 -Wall -Wextra
-Werror``, optionally with sanitizers) and loads the extension; the build is
cached by a hash of the sources, so a new configuration gives a new build and
the same one is reused. :class:`CStep` wraps it with the interface of
:class:`pll_codegen.fixed_model.FixedController`.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

from pll_codegen.config import Config
from pll_codegen.abi import cdef
from pll_codegen.emit import STATE_FIELDS, render_batch_source, render_sources, runtime_dir
from pll_codegen.fixed_model import FixedOutput
from pll_codegen.quantise import params_for

from .cbuild import build_cffi, build_dir

__all__ = ["CDEF", "build_controller", "CStep", "SANITIZE"]

#: -fno-wrapv undoes the -fwrapv of Python's own flags: signed overflow stays undefined, as on the target
CFLAGS = ["-O2", "-Wall", "-Wextra", "-Werror", "-std=c99", "-fno-wrapv"]
SANITIZE = ["-fsanitize=undefined,address", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]


#: the cffi declaration, from the binary-interface table, and the host's batch entry point
CDEF = cdef() + "\nvoid ctrl_step_batch(ctrl_state_t *s, const ctrl_input_t *in, ctrl_output_t *out, uint32_t k);\n"


def build_controller(cfg: Config, sanitize: bool = False):
    """Generate, compile and load the controller for ``cfg``: ``(ffi, lib)``."""
    params = params_for(cfg)
    files = render_sources(cfg, params)
    digest = hashlib.sha256("".join(files[k] for k in sorted(files)).encode()).hexdigest()[:16]
    src_dir = build_dir().parent / "src" / digest
    src_dir.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        p = src_dir / name
        if not p.is_file() or p.read_text() != text:
            p.write_text(text)
    # the batch entry point (host only) in the same translation unit: ctrl_step_batch calls
    # the one ctrl_step
    source = (src_dir / "pllc_controller.c").read_text() + "\n" + render_batch_source(cfg)
    args = CFLAGS + (SANITIZE if sanitize else [])
    return build_cffi(CDEF, source, name="pllc_san" if sanitize else "pllc",
                      include_dirs=[src_dir, runtime_dir()], extra_compile_args=args,
                      extra_link_args=SANITIZE if sanitize else [])


class CStep:
    """The C step behind the golden model's interface."""

    def __init__(self, cfg: Config, sanitize: bool = False):
        self.ffi, self.lib = build_controller(cfg, sanitize)
        self.vdc_nom = params_for(cfg).k("VDC_NOM_CODE")
        self.s = self.ffi.new("ctrl_state_t *")
        self.inp = self.ffi.new("ctrl_input_t *")
        self.out = self.ffi.new("ctrl_output_t *")
        self.lib.ctrl_init(self.s)

    def reset(self) -> None:
        self.lib.ctrl_init(self.s)

    def set_reference(self, id_q: int, iq_q: int, phi_bam: int) -> None:
        self.lib.ctrl_set_reference(self.s, id_q, iq_q, phi_bam)

    def latch(self, fault: int) -> None:
        self.lib.ctrl_latch(self.s, fault)

    def mcu_reset(self, recorded_fault: int = 0) -> None:
        """The firmware's boot: ctrl_init, then ctrl_latch of a recorded fault."""
        self.lib.ctrl_init(self.s)
        if recorded_fault:
            self.lib.ctrl_latch(self.s, recorded_fault)

    def step(self, i_abc, ig_abc, v_abc, flags: int = 0, vdc: int | None = None) -> FixedOutput:
        inp = self.inp
        inp.i_abc = i_abc
        inp.ig_abc = ig_abc
        inp.v_abc = v_abc
        inp.vdc = self.vdc_nom if vdc is None else vdc
        inp.flags = flags
        self.lib.ctrl_step(self.s, inp, self.out)
        o = self.out
        if o.observe:
            self.lib.ctrl_observe(self.s)    # the observer task, before the next period
        return FixedOutput(ccr=tuple(o.ccr), enable=o.enable, state=o.state, fault=o.fault,
                           telemetry=tuple(o.telemetry))

    def state_tuple(self) -> tuple:
        s = self.s
        out = []
        for name, _, n, _ in STATE_FIELDS:
            v = getattr(s, name)
            out.extend(list(v) if n > 1 else [v])
        return tuple(out)

    def set_state_tuple(self, t) -> None:
        t = list(t)
        k = 0
        for name, _, n, _ in STATE_FIELDS:
            if n > 1:
                setattr(self.s, name, t[k:k + n])
            else:
                setattr(self.s, name, t[k])
            k += n
