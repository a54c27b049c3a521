"""What every part of the PIL shares: its error, the core clock, and whether it can run here."""
from __future__ import annotations

import shutil

__all__ = ["F_CPU_HZ", "PilError", "pil_missing"]

#: SYSCLK = HCLK of the emulated STM32F407 [Hz] (the budget of the CPU load figures)
F_CPU_HZ = 168e6


class PilError(RuntimeError):
    """The emulated firmware did something the PIL cannot go on from (fault, runaway)."""


def pil_missing() -> str | None:
    """None when the PIL can run here, else the reason (for skips and messages)."""
    try:
        import unicorn  # noqa: F401
        import elftools  # noqa: F401
    except ImportError as e:  # pragma: no cover - depends on the environment
        return f"PIL needs unicorn and pyelftools (pip install 'pll-codegen[pil]'): {e}"
    from pll_codegen.firmware_build import toolchain_missing
    missing = toolchain_missing()
    if missing:
        return missing
    if not shutil.which("arm-none-eabi-objdump"):
        return "arm-none-eabi-objdump not found (binutils-arm-none-eabi)"
    return None

