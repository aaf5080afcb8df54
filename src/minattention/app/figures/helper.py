"""A second process that draws some of a run's figures while the main process draws the others.

Why: the figures of a run (four static figures in PNG and PDF, and the animation) are
single-threaded matplotlib work, about 5 s on the 2-core CI host, done after the solve when the
XLA threads are idle. A helper process draws about half of them in parallel. It is started when
the run begins (:class:`FigureHelper`), so its imports (NumPy and matplotlib, ~0.6 s) overlap
with the initial law and the solve instead of delaying the figures.

Protocol (two OS pipes, each end a :class:`multiprocessing.connection.Connection`; pickled tuples):

* parent → helper: ``("data", kwargs)`` once (the arguments of ``figure_steps``), then
  ``("draw", name)`` per figure step of :func:`minattention.app.figures.plots.figure_steps`; ``None`` ends it.
* helper → parent: ``("ok", name, [paths])`` or ``("error", name, exception, traceback text)``.

Robustness: the helper ignores SIGINT (the parent decides what an interrupt means) and ends when
its pipe closes (the parent ended, however it ended). A helper that dies loses only the figure
it was drawing: :func:`draw_steps` draws that one and the rest in the main process. An exception
raised while drawing (a full disk, a bad value) is raised again in the parent, as the same type.
Each figure is written to a temporary name and renamed (:mod:`minattention.app.figures.plots`), so a helper
killed half-way leaves no partial figure under its final name.
"""

from __future__ import annotations

import importlib.util
import os
import pickle
import signal
import site
import subprocess
import sys
import threading
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Callable

__all__ = ["FigureHelper", "draw_steps", "helper_wanted", "start_helper"]

#: Environment variable: "0" never starts a figure helper (one process draws every figure).
HELPER_ENV = "MINATTENTION_FIGURE_HELPER"


def helper_wanted() -> bool:
    """A helper pays off only with a second core to run on; ``MINATTENTION_FIGURE_HELPER=0``
    turns it off (e.g. where starting a process is not allowed). POSIX only (it passes pipe
    file descriptors to the helper)."""
    if os.environ.get(HELPER_ENV, "").strip() == "0" or os.name != "posix":
        return False
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return cores >= 2


def start_helper(wanted: bool | None = None, say: Callable[[str], None] = lambda line: None) -> "FigureHelper | None":
    """A started :class:`FigureHelper`, or None: not ``wanted`` (None: :func:`helper_wanted`), or
    no process could be started (process limits, memory; ``say`` gets one line and one process
    then draws every figure)."""
    if not (helper_wanted() if wanted is None else wanted):
        return None
    try:
        return FigureHelper()
    except OSError as exc:
        say(f"figure helper not started ({exc}); drawing the figures in this process")
        return None


def _child_env() -> dict:
    """The helper's environment: the parent's, and where minattention was imported from a
    folder outside the site directories (a source tree), that folder first on PYTHONPATH."""

    env = dict(os.environ)
    root = str(Path(importlib.util.find_spec("minattention").origin).resolve().parent.parent)
    sites = {str(Path(p).resolve()) for p in [*site.getsitepackages(), site.getusersitepackages()]}
    if root not in sites:
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _serve(conn) -> None:
    """The helper's loop (module docstring)."""
    from .plots import figure_steps  # the imports the parent does not wait for

    steps: dict[str, Callable[[], list]] = {}
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message is None:
            return
        kind, payload = message
        if kind == "data":
            steps = dict(figure_steps(**payload))
            continue
        try:
            paths = [str(p) for p in steps[payload]()]
            reply = ("ok", payload, paths)
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
            reply = ("error", payload, _picklable(exc), traceback.format_exc())
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return


def _picklable(exc: BaseException) -> BaseException:

    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - an exception type that does not pickle
        return RuntimeError(f"{type(exc).__name__}: {exc}")


class HelperDied(RuntimeError):
    """The helper process ended before it answered (killed, out of memory)."""


class FigureHelper:
    """One helper process (module docstring); start it early, hand it to :func:`draw_steps`,
    :meth:`close` it (also a context manager).

    The helper is a fresh interpreter (:data:`_BOOTSTRAP`) with a pipe pair of its own, not a
    :mod:`multiprocessing` child: the "spawn" start method would run the caller's main script
    again in the helper (a user's script without a ``__main__`` guard would run twice), and
    "fork" is unsafe in a process that already runs XLA's threads."""

    def __init__(self) -> None:
        to_child_r, to_child_w = os.pipe()
        from_child_r, from_child_w = os.pipe()
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-c", _BOOTSTRAP, str(to_child_r), str(from_child_w)],
                # its output is not the user's: a helper that fails is replaced (draw_steps), said once
                pass_fds=(to_child_r, from_child_w), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, env=_child_env(), close_fds=True,
            )
        finally:
            os.close(to_child_r)
            os.close(from_child_w)
        self._send = Connection(to_child_w, readable=False)
        self._recv = Connection(from_child_r, writable=False)
        self.busy: str | None = None
        self.answered = 0  # figures the helper drew

    @property
    def alive(self) -> bool:
        return self._process.poll() is None

    def send_data(self, figure_kwargs: dict) -> None:
        """The keyword arguments of :func:`minattention.app.figures.plots.figure_steps` for this run."""
        self._send.send(("data", figure_kwargs))

    def submit(self, name: str) -> None:
        self.busy = name
        try:
            self._send.send(("draw", name))
        except (EOFError, OSError) as exc:  # BrokenPipeError: the helper is gone
            self._process.wait()
            raise HelperDied(f"the figure helper ended (exit code {self._process.returncode}) before drawing {name}") from exc

    def answer(self) -> list[Path]:
        """The paths the submitted figure wrote; raises the helper's exception again, or
        :class:`HelperDied`. Blocks until there is an answer."""
        name, self.busy = self.busy, None
        try:
            reply = self._recv.recv()  # EOF once the helper is gone, however it ended
        except (EOFError, OSError) as exc:
            self._process.wait()
            raise HelperDied(f"the figure helper ended (exit code {self._process.returncode}) while drawing {name}") from exc
        if reply[0] == "ok":
            self.answered += 1
            return [Path(p) for p in reply[2]]
        _, _, exc, text = reply
        raise exc from RuntimeError(f"in the figure helper, drawing {name}:\n{text}")

    def close(self) -> None:
        """End the helper: it draws nothing more and exits by itself (its interpreter's exit
        takes ~0.5 s, not waited for here; a daemon thread reaps it)."""
        for conn, message in ((self._send, None), (self._recv, False)):
            try:
                if message is None:
                    conn.send(None)
                conn.close()
            except (EOFError, OSError):
                pass
        if self._process.poll() is None:
            threading.Thread(target=self._process.wait, name="minattention-figure-reaper", daemon=True).start()

    def kill(self) -> None:
        """End the helper at once (a run that failed or was interrupted while it drew)."""
        self._process.kill()
        self._process.wait()

    def __enter__(self) -> "FigureHelper":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def draw_steps(steps: list[tuple[str, Callable[[], list]]], done: Callable[[str], None],
               helper: FigureHelper | None = None, figure_kwargs: dict | None = None,
               say: Callable[[str], None] = lambda line: None) -> list[Path]:
    """Run the ``(name, draw)`` steps of :func:`minattention.app.figures.plots.figure_steps`, calling
    ``done(name)`` as each finishes; with a live ``helper`` (given ``figure_kwargs``: the
    arguments that made ``steps``) a thread feeds it steps from the end of the list while this
    thread draws from the front, so neither waits for the other. ``say`` gets one line if the
    helper fails (its figure and the rest are then drawn here). Returns the paths written, in the
    order of ``steps``."""
    pending = list(steps)
    paths: dict[str, list[Path]] = {}
    lock = threading.Lock()  # guards pending, paths and done (the reporter is not thread-safe)
    failure: list[BaseException] = []
    abandoned = threading.Event()  # this thread failed: the helper's end is expected, not news

    def take(from_end: bool):
        with lock:
            return (pending.pop() if from_end else pending.pop(0)) if pending else None

    def feed() -> None:  # in a thread: the helper's side; recv releases the GIL
        while (step := take(from_end=True)) is not None:
            name = step[0]
            try:
                helper.submit(name)
                drawn = helper.answer()
            except HelperDied as exc:  # not an OSError of the drawing itself: that is raised again
                if not abandoned.is_set():
                    say(f"{exc}; drawing the remaining figures in this process")
                with lock:
                    pending.insert(0, step)
                return
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
                failure.append(exc)
                return
            with lock:
                paths[name] = drawn
                done(name)

    feeder = None
    if helper is not None and helper.alive and len(pending) > 1:
        try:
            helper.send_data(figure_kwargs)
            feeder = threading.Thread(target=feed, name="minattention-figure-feeder", daemon=True)
            feeder.start()
        except (EOFError, OSError):
            feeder = None
    try:
        while True:
            while not failure and (step := take(from_end=False)) is not None:
                drawn = list(step[1]())
                with lock:
                    paths[step[0]] = drawn
                    done(step[0])
            if feeder is None:
                break
            feeder.join()  # returns when the helper's list is empty or it failed
            feeder = None  # a step it gave back (helper died) is drawn by the loop above
    except BaseException:  # this thread failed or was interrupted: the helper's figure is not wanted
        abandoned.set()
        if feeder is not None:
            helper.kill()  # no figure lands after the run has ended; it also ends the feeder's wait
            feeder.join()
        raise
    if failure:
        raise failure[0]
    return [p for name, _ in steps for p in paths[name]]


class _Duplex:
    """The helper's two pipe ends as one connection for :func:`_serve`."""

    def __init__(self, read_fd: int, write_fd: int) -> None:
        self._in = Connection(read_fd, writable=False)
        self._out = Connection(write_fd, readable=False)

    def recv(self):
        return self._in.recv()

    def send(self, obj) -> None:
        self._out.send(obj)


def _helper_main(read_fd: int, write_fd: int) -> None:
    """The helper process's entry point (:data:`_BOOTSTRAP`)."""
    from minattention_cli import tune_gc  # signal, os, sys only: no jax

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt means
    from . import plots  # noqa: F401  (imported first, then kept out of the collections)

    tune_gc()
    _serve(_Duplex(read_fd, write_fd))


#: The helper's program: minattention as a bare namespace, so that importing this module and
#: ``plots`` (numpy and matplotlib only) does not run the package's ``__init__`` (jax and the
#: whole library: ~1 s of CPU taken from the solve running beside it).
_BARE_PACKAGE = """
import importlib.util, sys, types
spec = importlib.util.find_spec("minattention")
package = types.ModuleType("minattention")
package.__path__ = list(spec.submodule_search_locations)
sys.modules["minattention"] = package
"""
_BOOTSTRAP = _BARE_PACKAGE + """
from minattention.app.figures.helper import _helper_main
_helper_main(int(sys.argv[1]), int(sys.argv[2]))
"""
