"""Keeps torch from loading triton next to Mesa's LLVM, which segfaults.

torch's optimizers import triton on first use, and libtriton's LLVM crashes the process once
Mesa's LLVM (loaded with EGL, e.g. by ``dm_control.suite`` rendering) is there. Importing this
module first loads triton while that is still safe, or else marks it unavailable (torch then runs
without it; nothing here compiles kernels).
"""

from __future__ import annotations

import contextlib
import sys


def _mesa_llvm_loaded() -> bool:
    """Whether Mesa's LLVM (loaded with EGL, e.g. by ``dm_control.suite``) is in this process."""
    try:
        with open("/proc/self/maps", encoding="utf-8") as maps:
            return any("libLLVM" in line for line in maps)
    except OSError:
        return False


def load_triton_safely() -> None:
    """torch's optimizers import triton on first use, and libtriton's LLVM segfaults once Mesa's
    LLVM is loaded. Import triton first while that is possible; else make it unavailable (torch
    then runs without it: nothing here compiles kernels)."""
    if "triton" in sys.modules:
        return
    if _mesa_llvm_loaded():
        sys.modules["triton"] = None  # `import triton` raises ImportError from now on
        return
    with contextlib.suppress(ImportError):
        import triton  # noqa: F401


load_triton_safely()
