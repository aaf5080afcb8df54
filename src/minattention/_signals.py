"""SIGINT/SIGTERM for the command line: interrupts that are never lost, and SIGTERM honoured
within :data:`GRACE_S` even while the main thread is inside a long XLA computation.

Python runs signal handlers in the main thread between bytecodes only: a KeyboardInterrupt raised
while a garbage-collector callback runs (jax registers one) is printed as "Exception ignored" and
lost, and a handler waits for a long compiled computation to return. Hence:

* :func:`pending` records every signal; the CLI checks it at its safe points (between phases,
  after the command) and :func:`minattention.solve` at every trial evaluation, so a swallowed
  KeyboardInterrupt still ends the run with exit status 130;
* a watchdog thread is woken by the C-level handler (``signal.set_wakeup_fd``) at once; if the
  main thread has not finished :data:`GRACE_S` seconds after a SIGTERM (or after a second
  SIGINT), it runs the registered emergency actions (:func:`emergency`: the solve writes its last
  consistent checkpoint, the CLI releases its folder lock), prints one line and ends the process
  with ``os._exit(143)`` (130 for SIGINT).

Only the CLI arms the watchdog (:class:`Guard`); a library caller's process is never ended by
minattention. ``MINATTENTION_SIGTERM_GRACE_S`` overrides the grace time (tests).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import sys
import threading
from typing import Callable, Iterator

__all__ = ["GRACE_S", "pending", "clear", "record", "emergency", "Guard"]

#: Seconds the watchdog waits after SIGTERM for the main thread to stop by itself.
GRACE_S = 1.0

_pending: list[str] = []
_actions: list[Callable[[], str | None]] = []
_lock = threading.Lock()


def pending() -> list[str]:
    """Signal names received since the last :func:`clear` (oldest first)."""
    return list(_pending)


def record(name: str) -> None:
    _pending.append(name)


def clear() -> None:
    _pending.clear()


@contextlib.contextmanager
def emergency(action: Callable[[], str | None]) -> Iterator[None]:
    """Register ``action`` (returns a text for the final line, or None) for the watchdog's hard
    exit while inside the ``with`` block; last registered runs first."""
    with _lock:
        _actions.append(action)
    try:
        yield
    finally:
        with _lock:
            if action in _actions:
                _actions.remove(action)


def _grace() -> float:
    try:
        return float(os.environ.get("MINATTENTION_SIGTERM_GRACE_S", GRACE_S))
    except ValueError:
        return GRACE_S


class Interrupted(KeyboardInterrupt):
    """A signal outside a solve (CLI start-up, initial law, rollouts, figures)."""

    def __init__(self, name: str) -> None:
        self.signal = name
        self.checkpoint = None
        super().__init__(f"interrupted by {name}")

    @property
    def exit_code(self) -> int:
        return 143 if self.signal == "SIGTERM" else 130


def raise_if_pending() -> None:
    """A safe point: raise :class:`Interrupted` if a signal was received (even one whose
    exception was swallowed)."""
    if _pending:
        raise Interrupted(_pending[0])


class Guard:
    """The CLI's signal handling for the duration of a command (main thread only; elsewhere a
    no-op): handlers that record and raise, and the watchdog (module docstring)."""

    def __init__(self, prefix: str = "minattention: error: ") -> None:
        self.prefix = prefix
        self.active = threading.current_thread() is threading.main_thread()
        self.done = threading.Event()
        self._previous: dict = {}
        self._socks = None
        self._old_fd = -1
        self._thread = None

    @staticmethod
    def _on_signal(signum, frame):
        name = signal.Signals(signum).name
        record(name)
        raise Interrupted(name)

    def __enter__(self) -> "Guard":
        clear()
        if not self.active:
            return self
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._on_signal)
        reader, writer = socket.socketpair()
        writer.setblocking(False)
        self._socks = (reader, writer)
        self._old_fd = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._watch, name="minattention-signal-watchdog", daemon=True)
        self._thread.start()
        return self

    def _watch(self) -> None:
        reader = self._socks[0]
        sigints = 0
        while True:
            try:
                data = reader.recv(64)
            except OSError:
                return
            if not data or self.done.is_set():
                return
            for byte in data:
                if byte == signal.SIGTERM or (byte == signal.SIGINT and (sigints := sigints + 1) >= 2):
                    name = signal.Signals(byte).name
                    if not self.done.wait(_grace()):
                        self._hard_exit(name)
                    return

    def _hard_exit(self, name: str) -> None:
        texts = []
        with _lock:
            actions = list(reversed(_actions))
        for action in actions:
            try:
                text = action()
            except BaseException as exc:  # report, go on: the process ends anyway
                text = f"({type(exc).__name__} in an exit action: {exc})"
            if text:
                texts.append(text)
        line = f"interrupted by {name}" + ("; " + "; ".join(texts) if texts else "; nothing was saved")
        try:
            sys.stderr.write(self.prefix + line + "\n")
            sys.stderr.flush()
        finally:
            os._exit(143 if name == "SIGTERM" else 130)

    def __exit__(self, *exc) -> bool:
        self.done.set()
        if not self.active:
            return False
        signal.set_wakeup_fd(self._old_fd)
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        try:
            self._socks[1].send(b"\0")  # wakes the watchdog, which sees done and returns
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=5)
        for s in self._socks:
            s.close()
        return False
