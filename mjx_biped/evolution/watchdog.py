"""A watchdog that ends a run whose generation has stopped making progress, with a clear message.

A deadlocked XLA runtime (issue 13: every CPU pool thread waiting on the others) never returns
and never raises, so the main thread cannot notice it. This thread does: when no generation has
finished for far longer than generations take, and (on the CPU) the process has used no CPU time
for a while, it prints what happened and what to do, and ends the process with
:data:`EXIT_STALLED`. Checkpoints are written atomically after finished generations only, so the
last one is intact and ``--resume`` continues from it.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable

EXIT_STALLED = 75  # EX_TEMPFAIL: try again (with --resume)
DEFAULT_STALL_MINUTES = 10.0
DEFAULT_STALL_SECONDS = 60.0 * DEFAULT_STALL_MINUTES


@dataclass(frozen=True)
class Stall:
    """When a run counts as stalled, and what it then says to do.

    ``seconds`` without a finished generation (None or 0: never; a :class:`Watchdog` also waits 10x the
    last generation's time); ``hint()``, asked when the stall comes, the command that continues (the CLI's:
    what continues depends on what the run has written by then); None: the generic how-to."""

    seconds: float | None = DEFAULT_STALL_SECONDS
    hint: Callable[[], str] | None = None

    def watchdog(self, describe: Callable[[], str], require_idle: bool) -> "Watchdog | None":
        """The watchdog of a run (None when off)."""
        return Watchdog(self.seconds, describe, require_idle=require_idle, continue_with=self.hint) \
            if self.seconds else None


NO_STALL = Stall(None)  # no watchdog


def cpu_seconds() -> float:
    """User + system CPU time of this process (all threads)."""
    t = os.times()
    return t.user + t.system


class Watchdog:
    """Watches generation progress from a daemon thread.

    Stalled when no :meth:`progress` call came for ``max(timeout_s, factor x the last generation's
    duration)`` and, if ``require_idle`` (a CPU backend: a computation there keeps the CPU busy;
    a GPU host may rightly idle while it waits), the process used under ``idle_cpu_fraction`` of one core
    in the last ``idle_window_s`` seconds. Then ``on_stall(message)`` runs; by default it prints the
    message, with the command that continues (``continue_with()``, asked then: what continues depends on what
    the run has written by that time), and ends the process with :data:`EXIT_STALLED`.
    """

    def __init__(self, timeout_s: float, describe: Callable[[], str], require_idle: bool = True,
                 factor: float = 10.0, idle_window_s: float = 60.0, idle_cpu_fraction: float = 0.02,
                 poll_s: float = 1.0, on_stall: Callable[[str], None] | None = None,
                 continue_with: Callable[[], str] | None = None):
        self.timeout_s, self.factor, self.require_idle = timeout_s, factor, require_idle
        self.idle_window_s, self.idle_fraction, self.poll_s = min(idle_window_s, timeout_s), idle_cpu_fraction, poll_s
        self.describe = describe
        self.on_stall = on_stall or (lambda message: _exit_stalled(message, continue_with() if continue_with else None))
        self._last = time.monotonic()
        self._last_duration = 0.0
        self._cpu: list[tuple[float, float]] = []  # (time, cpu seconds) samples of the idle window
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="mjx_biped-watchdog", daemon=True)

    def __enter__(self) -> "Watchdog":
        self._last = time.monotonic()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def progress(self) -> None:
        """A generation finished."""
        now = time.monotonic()
        self._last_duration, self._last = now - self._last, now

    def limit_s(self) -> float:
        return max(self.timeout_s, self.factor * self._last_duration)

    def _idle(self, now: float) -> bool:
        self._cpu.append((now, cpu_seconds()))
        while self._cpu and now - self._cpu[0][0] > self.idle_window_s:
            self._cpu.pop(0)
        t0, c0 = self._cpu[0]
        return (now - t0 >= self.idle_window_s - 2 * self.poll_s
                and self._cpu[-1][1] - c0 < self.idle_fraction * (now - t0))

    def _watch(self) -> None:
        while not self._stop.wait(self.poll_s):
            now = time.monotonic()
            idle = self._idle(now)
            waited = now - self._last
            if waited > self.limit_s() and (idle or not self.require_idle):
                state = "the process idle at 0 % CPU" if idle else "the device busy or stuck"
                self.on_stall(f"no progress for {waited:.0f} s ({state}) in {self.describe()}")
                return


def _exit_stalled(message: str, command: str | None = None) -> None:
    how = (f"continue with: {command}" if command else
           "the same command continues from it (evolve, reproduce or sweep with\n  --resume added; mjx-biped "
           "resume DIR as it was)")
    print(f"\nmjx-biped: error: {message}.\n"
          "  Likely cause: XLA's CPU thread pool deadlocked (every worker waiting on the others, as in "
          "batched LAPACK calls, issue 13), or a device that stopped answering.\n"
          f"  The last checkpoint is intact: {how}.\n"
          "  (--stall-minutes sets how long a generation may make no progress; 0 turns this check off.)",
          file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(EXIT_STALLED)  # the main thread is blocked in native code: only an exit ends it
