"""The ``minattention`` console script's entry point, outside the package on purpose.

``import minattention`` imports jax (seconds): a Ctrl-C landing there would end in a Python
traceback before :func:`minattention.app.cli.main` could handle it. This module installs the SIGINT
and SIGTERM handlers first, then imports the package inside them: an interrupt during start-up
is one line and exit status 130 (143 for SIGTERM), never a traceback.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from typing import NoReturn

__all__ = ["console", "exit_without_teardown", "main", "tune_gc"]


class _StartupInterrupt(KeyboardInterrupt):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.signal = name


def _on_signal(signum, frame):
    raise _StartupInterrupt(signal.Signals(signum).name)


def _test_pause() -> None:
    """Test hook: with MINATTENTION_TEST_PAUSE_AT_STARTUP=DIR, write DIR/.paused and wait for
    DIR/.continue before importing the package (tests signal the process during start-up)."""
    folder = os.environ.get("MINATTENTION_TEST_PAUSE_AT_STARTUP")
    if not folder:
        return
    with open(os.path.join(folder, ".paused"), "w") as fh:
        fh.write(str(os.getpid()))
    deadline = time.monotonic() + 600
    while not os.path.exists(os.path.join(folder, ".continue")) and time.monotonic() < deadline:
        time.sleep(0.01)


def tune_gc() -> None:
    """The garbage collector for one command in a process of its own.

    Everything imported so far (jax, NumPy, minattention: long-lived objects) is frozen out of
    the collections, and the youngest generation is collected every 50 000 allocations instead of
    700. Tracing a program allocates many short-lived objects, and each collection also scanned
    the imported ones. Measured on a second ``reproduce --experiment 1`` (2-core CI host): 743 →
    230 collections, 0.9 → 0.25 s spent in them, the same peak memory (~600 MB). Only processes of
    minattention's own call it (the console entry points and the figure helper): ``main`` called
    in a caller's process leaves its collector alone."""
    import gc

    gc.freeze()
    gc.set_threshold(50_000, 20, 10)


def main(argv=None, *, own_process: bool = False) -> int:
    """Install the signal handlers, import :mod:`minattention.app.cli`, run its ``main``
    (``own_process``: the console script, which also tunes the collector, :func:`tune_gc`)."""
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _on_signal)
        _test_pause()
        from minattention.app.cli import main as cli_main
        if own_process:
            tune_gc()
    except KeyboardInterrupt as exc:
        name = getattr(exc, "signal", "SIGINT")
        print(f"minattention: error: interrupted by {name} during start-up; nothing was written",
              file=sys.stderr, flush=True)
        return 143 if name == "SIGTERM" else 130
    try:
        return cli_main(argv)  # installs its own handlers at once
    except KeyboardInterrupt as exc:  # the few instructions before it does
        name = getattr(exc, "signal", "SIGINT")
        print(f"minattention: error: interrupted by {name}", file=sys.stderr, flush=True)
        return 143 if name == "SIGTERM" else 130


def exit_without_teardown(code: int) -> NoReturn:
    """End the process with ``code`` as ``sys.exit`` would, less the interpreter's teardown.

    With jax loaded, tearing the interpreter down (every module's objects, XLA's clients and
    thread pools) takes ~0.8 s after the command has finished (measured on the 2-core CI host);
    the shell would wait for it after every command. What a normal exit does that matters is
    kept: the ``atexit`` functions run (logging, multiprocessing, Ray), then stdout and stderr
    are flushed. Where a non-daemon thread is still running (which a normal exit would wait
    for), it is a normal exit."""
    import atexit
    import threading

    if any(t is not threading.main_thread() and not t.daemon and t.is_alive() for t in threading.enumerate()):
        sys.exit(code)
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed pipe: nothing more can be said
                pass
        os._exit(code if isinstance(code, int) else 1)


def console() -> NoReturn:
    """The console script: :func:`main` in a process of its own, then :func:`exit_without_teardown`."""
    exit_without_teardown(main(own_process=True))


if __name__ == "__main__":
    console()
