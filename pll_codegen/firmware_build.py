"""Build the STM32F407 firmware image for a configuration.

``build_firmware(cfg)`` generates the sources into ``<build>/generated``, then
runs the firmware's own Makefile (``firmware_stm32f407/Makefile``, shipped as
``pll_codegen.firmware``) with ``arm-none-eabi-gcc``, out of tree: the source
folder is never written. The build folder is keyed by a hash of the generated
sources, so the same configuration reuses its build.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .config import Config, ConfigError
from .emit import firmware_dir, generate, render_sources
from .provenance import cache_dir
from .facts import facts_for
from .quantise import params_for

__all__ = ["FirmwareBuild", "build_firmware", "toolchain_missing", "check_make_path"]


@dataclass(frozen=True)
class FirmwareBuild:
    """Where a firmware build put its files."""
    root: Path
    generated: Path
    elf: Path
    bin: Path
    hex: Path
    map: Path
    log: str


def toolchain_missing() -> str | None:
    """None when arm-none-eabi-gcc is on PATH, else what to install."""
    if shutil.which("arm-none-eabi-gcc"):
        return None
    return ("arm-none-eabi-gcc not found: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
            "binutils-arm-none-eabi")


#: characters a path handed to make may contain: make expands ``$`` (``$(shell ...)``)
#: in command-line variables, splits words at blanks, and its recipes pass the path to
#: the shell; a path with any other character is refused, not quoted
_MAKE_SAFE = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-+/")


def check_make_path(path: Path, what: str = "--out") -> Path:
    """``path`` if make can take it literally, else a :class:`ConfigError` naming ``what``."""
    bad = sorted({c for c in str(path) if c not in _MAKE_SAFE})
    if bad:
        raise ConfigError(what, str(path), "make cannot take this path literally (it contains "
                          + " ".join(repr(c) for c in bad) + "); use letters, digits and . _ - + /")
    return path


def _default_root() -> Path:
    return cache_dir("firmware")


def build_firmware(cfg: Config, root: Path | None = None, jobs: int = 2, params=None) -> FirmwareBuild:
    """Generate and build; returns the paths of the ELF, BIN, HEX and map.

    Raises
    ------
    ConfigError
        If the toolchain is missing or the build fails (the message has the tail of the log).
    """
    root_given = root is not None
    if root_given:
        check_make_path(Path(root).resolve())   # before any work
    facts_for(cfg)                       # refuse an impossible board before the range analysis
    missing = toolchain_missing()
    if missing:
        raise ConfigError("toolchain", "arm-none-eabi-gcc", missing)
    params = params_for(cfg) if params is None else params
    files = render_sources(cfg, params)
    fw = firmware_dir()
    h = hashlib.sha256()
    for k in sorted(files):
        h.update(files[k].encode())
    for p in sorted(fw.rglob("*")):
        if "generated" in p.relative_to(fw).parts or "build" in p.relative_to(fw).parts:
            continue
        if p.is_file() and (p.suffix in (".c", ".h", ".ld") or p.name == "Makefile"):
            h.update(p.read_bytes())
    from host_sim.cbuild import compiler_id
    h.update(compiler_id("arm-none-eabi-gcc").encode())
    if root_given:
        # absolute: make runs in the firmware directory (-C), where a relative path would point elsewhere
        return _make(cfg, params, fw, Path(root).resolve(), jobs)
    root = _default_root() / h.hexdigest()[:16]
    check_make_path(root, "firmware build folder (PLLC_BUILD_DIR, XDG_CACHE_HOME or HOME)")
    done = _paths(root, "")
    if done.elf.exists() and (root / "build.log").exists():
        return _paths(root, (root / "build.log").read_text())
    # the cached build: made in a folder of its own, then renamed into place, so that
    # processes building the same image at once (test workers) never share a folder
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=root.name + ".", dir=root.parent))
    try:
        built = _make(cfg, params, fw, tmp, jobs)
        (tmp / "build.log").write_text(built.log)
        try:
            os.rename(tmp, root)
        except OSError:                 # another process finished first, or an older unfinished folder
            if not done.elf.exists():
                shutil.rmtree(root, ignore_errors=True)
                os.rename(tmp, root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return _paths(root, (root / "build.log").read_text())


def _paths(root: Path, log: str) -> FirmwareBuild:
    build = root / "build"
    return FirmwareBuild(root=root, generated=root / "generated", elf=build / "firmware.elf",
                         bin=build / "firmware.bin", hex=build / "firmware.hex", map=build / "firmware.map", log=log)


def _make(cfg: Config, params, fw: Path, root: Path, jobs: int) -> FirmwareBuild:
    check_make_path(root)
    gen = root / "generated"
    generate(cfg, gen, params)
    build = root / "build"
    cmd = ["make", "-C", str(fw), f"GENERATED_DIR={gen}", f"BUILD={build}", f"-j{jobs}", "all"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    log = r.stdout + r.stderr
    if r.returncode != 0:
        tail = " | ".join(log.strip().splitlines()[-6:])
        raise ConfigError("firmware build", str(build), f"make failed: {tail}")
    return _paths(root, log)
