"""The controller's interface structs as the PIL writes and reads them in the target's memory.

``ctrl_input_t`` and ``ctrl_output_t`` (``pllc_controller.h``) are packed and unpacked
with :data:`_IN` and :data:`_OUT`, derived from the binary-interface table
(:mod:`pll_codegen.abi`) like the header and the cffi declaration;
:func:`check_layout` compares them, and the cffi declaration of
:mod:`host_sim.sil` (plain integer types: the x86-64 and the ARM EABI layouts agree),
with the ELF's DWARF.
"""
from __future__ import annotations

import struct

from pll_codegen import abi

from .common import PilError

__all__ = ["CTRL_IN_BREAK", "CTRL_IN_RESET", "CTRL_IN_ENABLE", "check_layout"]

_IN = struct.Struct(abi.struct_format(abi.INPUT))      # ctrl_input_t
_OUT = struct.Struct(abi.struct_format(abi.OUTPUT))    # ctrl_output_t

#: ctrl_input_t.flags: BKIN active during the sample; the fault acknowledge; the operator enable
CTRL_IN_BREAK, CTRL_IN_RESET = abi.FLAG_BITS["BREAK"], abi.FLAG_BITS["RESET"]
CTRL_IN_ENABLE = abi.FLAG_BITS["ENABLE"]


def check_layout(ffi, img) -> None:
    """The cffi layout (x86-64) must be the ARM one: compared with the ELF's DWARF
    (:meth:`pll_codegen.elf.ElfImage.struct_layout`), and :data:`_IN` / :data:`_OUT`
    with the cffi layout. Raises :class:`PilError` on a difference."""
    for t in ("ctrl_state_t", "ctrl_input_t", "ctrl_output_t"):
        dw = img.struct_layout(t)
        if dw is None:
            continue                                    # no debug info: trust the EABI rule
        size, members = dw
        if size != ffi.sizeof(t):
            raise PilError(f"{t}: {size} bytes on the target, {ffi.sizeof(t)} in host_sim.sil.CDEF")
        for name, off in members.items():
            if ffi.offsetof(t, name) != off:
                raise PilError(f"{t}.{name}: offset {off} on the target, {ffi.offsetof(t, name)} on the host")
    for st, fields in ((_IN, abi.INPUT), (_OUT, abi.OUTPUT)):
        t = "ctrl_input_t" if fields is abi.INPUT else "ctrl_output_t"
        if st.size != ffi.sizeof(t):
            raise PilError(f"{t}: {st.size} bytes in the struct layout of pll_codegen.abi, {ffi.sizeof(t)} in cffi")
