"""Waiting in tests on what happens, never for a fixed time: a predicate polled under a generous
ceiling (a loaded 2-core machine is slow, not wrong), and a child's output read as it comes."""

from __future__ import annotations

import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path


class LiveLog:
    """A child's output (text, piped) read as it comes, so that a test can wait on what it logs,
    and kept whole; read it only through this once made."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._reader = threading.Thread(target=lambda: self.lines.extend(iter(proc.stdout.readline, "")),
                                        daemon=True)
        self._reader.start()

    def text(self) -> str:
        """Everything logged so far; once the process has ended, all of it."""
        if self.proc.poll() is not None:
            self._reader.join(timeout=10)
        return "".join(self.lines)

    def wait_line(self, predicate: Callable[[str], bool], timeout: float, what: str, since: int = 0) -> str:
        """The first line from line ``since`` on for which ``predicate`` holds (see ``wait_for``)."""
        found: list[str] = []

        def seen() -> bool:
            found.extend(line for line in list(self.lines)[since:] if predicate(line))
            return bool(found)

        wait_for(seen, timeout, what, self.proc, self)
        return found[0]


def wait_for(predicate: Callable[[], object], timeout: float, what: str, proc: subprocess.Popen | None = None,
             log: LiveLog | Path | None = None) -> None:
    """Polls ``predicate`` every 20 ms until it holds. Fails after ``timeout`` s, a ceiling for a
    loaded machine, or as soon as ``proc`` ends, with the end of ``log`` (or of ``proc``'s output)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        ended = proc is not None and proc.poll() is not None
        if ended or time.monotonic() > deadline:
            if isinstance(log, LiveLog):
                tail = log.text()
            elif log is not None:
                tail = log.read_text() if log.exists() else ""
            else:
                tail = proc.stdout.read() if ended and proc.stdout is not None else ""
            state = f"the process ended (rc {proc.returncode})" if ended else f"timed out after {timeout:.0f} s"
            raise AssertionError(f"{state} waiting for {what}" + (f":\n{tail[-3000:]}" if tail else ""))
        time.sleep(0.02)
