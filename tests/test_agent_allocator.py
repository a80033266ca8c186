"""keep_freed_memory, watched through the heap's break in a process of its own (a clean heap)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE = """
import ctypes, ctypes.util, json
import numpy as np
from vibr_learner.agent.allocator import keep_freed_memory
libc = ctypes.CDLL(ctypes.util.find_library("c"))
libc.sbrk.restype = ctypes.c_void_p
libc.sbrk.argtypes = [ctypes.c_ssize_t]
applied = keep_freed_memory()
before = libc.sbrk(0)
block = np.ones(64 << 20, np.uint8)  # 64 MB: over glibc's largest mmap threshold (32 MB)
grown = libc.sbrk(0)
del block
print(json.dumps({"applied": applied, "grown": grown - before, "after_free": libc.sbrk(0) - before}))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc")
def test_a_freed_large_block_comes_from_the_heap_and_stays_in_it() -> None:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=60)
    probe = json.loads(out.stdout.strip().splitlines()[-1])
    assert probe["applied"]
    assert probe["grown"] >= 60 << 20, probe  # not an mmap of its own (the top may have had some free)
    assert probe["after_free"] == probe["grown"], probe  # not trimmed: the next update reuses warm pages
