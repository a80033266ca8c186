"""Keeps freed CPU memory in the process, so the update's large activations (tens of MB
each) reuse warm pages instead of being mmap'ed, zero-filled and unmapped on every step.

With glibc's defaults every tensor over 32 MB is a fresh mmap: a K=2 update at batch 128
took ~390k page faults per step; with mmap off and trimming off it takes a fraction.
mallopt's value is a C int: trimming is off at -1 (mallopt(3)). A larger number does not fit
and ctypes wraps it silently: 1 << 40 became 0, a trim on every free, which cost a fresh K=2
run at batch 128 ~55k page faults per update (a resumed one, whose heap top was pinned, few).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_MAX = -4
TRIM_NEVER = -1  # mallopt(3): M_TRIM_THRESHOLD -1 disables trimming
_applied = False


def keep_freed_memory() -> bool:
    """Tells glibc malloc never to mmap and never to return freed heap memory to the OS.
    Process-wide and idempotent; returns whether it applied (False off glibc)."""
    global _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        _applied = bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_NEVER))
    except (OSError, AttributeError):  # not glibc
        return False
    return _applied
