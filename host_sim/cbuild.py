"""Compile a C snippet with cffi (API mode) and load it, cached by a hash of the inputs.

Used by the SIL runner and the tests to call generated or hand-written C::

    ffi, lib = build_cffi("int add(int, int);", "int add(int a, int b) { return a + b; }")
    assert lib.add(2, 3) == 5

The cache key covers the cdef, the source, the compile/link arguments, the
contents of every ``*.h`` in the include directories and of the extra
``depends`` files, the compiler and the Python/cffi versions. The module name
contains the key, so a changed header gives a new module even within one Python
process (an extension module cannot be reloaded). Builds go to a private temp
directory and are renamed into place, so concurrent test runs do not collide.

:func:`build_exe` does the same for a plain compiler invocation (a standalone
executable, e.g. with sanitizers, or a cross-compiled object).

The cache lives in ``cffi`` under :func:`pll_codegen.provenance.cache_dir`
(``$PLLC_BUILD_DIR``, else ``$XDG_CACHE_HOME/pll-codegen``, else ``~/.cache/pll-codegen``).
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

import cffi

from pll_codegen.provenance import cache_dir

__all__ = ["build_cffi", "build_exe", "build_dir", "compiler_id"]

_LOADED: dict[str, tuple[object, object]] = {}


def build_dir() -> Path:
    """The cache directory (created if missing)."""
    d = cache_dir("cffi")
    d.mkdir(parents=True, exist_ok=True)
    return d


def compiler_id(cc: str | None = None) -> str:
    """First line of ``<cc> --version`` (part of the cache key)."""
    cc = cc or os.environ.get("CC") or sysconfig.get_config_var("CC").split()[0]
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return cc
    return out.splitlines()[0] if out else cc


def _digest(parts: Iterable[bytes]) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(len(p).to_bytes(8, "little"))
        h.update(p)
    return h.hexdigest()[:16]


def build_cffi(
    cdef: str,
    source: str,
    *,
    name: str = "cmod",
    include_dirs: Sequence[str | os.PathLike] = (),
    extra_compile_args: Sequence[str] = (),
    extra_link_args: Sequence[str] = (),
    depends: Sequence[str | os.PathLike] = (),
):
    """Build (or reuse) a cffi API-mode extension and return ``(ffi, lib)``.

    Parameters
    ----------
    cdef : str
        Declarations visible to Python (``ffi.cdef``).
    source : str
        C source compiled into the module (``ffi.set_source``); it must define
        or include what ``cdef`` declares.
    name : str
        Readable prefix of the module name.
    include_dirs : sequence of path
        ``-I`` directories; their ``*.h`` files are part of the cache key.
    extra_compile_args, extra_link_args : sequence of str
        Passed to the compiler and linker (e.g. ``["-O2", "-Werror"]``).
    depends : sequence of path
        Further files whose contents invalidate the cache.

    Returns
    -------
    (cffi.FFI, module.lib)
    """
    if not name.isidentifier():
        raise ValueError(f"name = {name!r}: must be a Python identifier")
    inc = [Path(d).resolve() for d in include_dirs]
    files = sorted({p for d in inc if d.is_dir() for p in d.glob("*.h")} | {Path(p).resolve() for p in depends})
    key = _digest(
        [cdef.encode(), source.encode(), "\0".join(extra_compile_args).encode(),
         "\0".join(extra_link_args).encode(), "\0".join(map(str, inc)).encode(),
         compiler_id().encode(), sys.version.encode(), cffi.__version__.encode()]
        + [str(p).encode() + b"\0" + p.read_bytes() for p in files]
    )
    modname = f"_{name}_{key}"
    if modname in _LOADED:
        return _LOADED[modname]

    out_dir = build_dir()
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    target = out_dir / (modname + suffix)
    if not target.exists():
        ffib = cffi.FFI()
        ffib.cdef(cdef)
        ffib.set_source(
            modname,
            source,
            include_dirs=[str(d) for d in inc],
            extra_compile_args=list(extra_compile_args),
            extra_link_args=list(extra_link_args),
        )
        tmp = Path(tempfile.mkdtemp(prefix=modname + ".", dir=out_dir))
        try:
            built = Path(ffib.compile(tmpdir=str(tmp), verbose=False))
            os.replace(built, target)  # atomic within one file system
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    spec = importlib.util.spec_from_file_location(modname, target)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    _LOADED[modname] = (mod.ffi, mod.lib)
    return _LOADED[modname]


def build_exe(
    source: str,
    *,
    name: str = "prog",
    cc: str = "gcc",
    args: Sequence[str] = (),
    include_dirs: Sequence[str | os.PathLike] = (),
    depends: Sequence[str | os.PathLike] = (),
    suffix: str = "",
) -> Path:
    """Compile ``source`` with ``cc <args> -I... src.c -o <out>``, cached; return the output path.

    ``args`` decides what is built (add ``-c`` and ``suffix=".o"`` for an object).
    Raises :class:`RuntimeError` with the command and the compiler's messages on failure.
    """
    inc = [Path(d).resolve() for d in include_dirs]
    files = sorted({p for d in inc if d.is_dir() for p in d.glob("*.h")} | {Path(p).resolve() for p in depends})
    key = _digest(
        [source.encode(), cc.encode(), "\0".join(args).encode(), "\0".join(map(str, inc)).encode(),
         compiler_id(cc).encode()]
        + [str(p).encode() + b"\0" + p.read_bytes() for p in files]
    )
    out_dir = build_dir()
    target = out_dir / f"{name}_{key}{suffix}"
    if target.exists():
        return target
    tmp = Path(tempfile.mkdtemp(prefix=f"{name}_{key}.", dir=out_dir))
    try:
        src = tmp / f"{name}.c"
        src.write_text(source)
        out = tmp / ("out" + suffix)
        cmd = [cc, *args, *[f"-I{d}" for d in inc], str(src), "-o", str(out)]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}\n{res.stdout}{res.stderr}")
        os.replace(out, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target
