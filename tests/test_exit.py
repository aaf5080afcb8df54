"""minattention_cli: exit_without_teardown keeps the exit status, the atexit functions, buffered
output and running non-daemon threads as with ``sys.exit``; the console script tunes the garbage
collector, a call in a caller's process does not."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[1] / "src")

CHILD = r"""
import atexit, sys
from minattention_cli import exit_without_teardown
out = sys.argv[1]
atexit.register(lambda: open(out + ".atexit", "w").write("ran"))
sys.stdout.write("x" * 100_000)  # buffered, not flushed (stdout is a pipe)
exit_without_teardown(7)
"""


def _run(tmp_path, *extra):
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "f"), *extra], capture_output=True, text=True,
                          env=env, timeout=120)


def test_status_atexit_functions_and_buffered_output_are_kept(tmp_path):
    proc = _run(tmp_path)
    assert proc.returncode == 7, proc.stderr
    assert proc.stdout == "x" * 100_000
    assert (tmp_path / "f.atexit").read_text() == "ran"


def test_a_running_non_daemon_thread_gets_a_normal_exit(monkeypatch):
    import atexit
    import threading

    import minattention_cli

    calls = []

    class Stop(Exception):
        pass

    def record(kind):
        def fn(code):
            calls.append((kind, code))
            raise Stop
        return fn

    monkeypatch.setattr(minattention_cli.sys, "exit", record("sys.exit"))
    monkeypatch.setattr(minattention_cli.os, "_exit", record("os._exit"))
    monkeypatch.setattr(atexit, "_run_exitfuncs", lambda: calls.append(("atexit", None)))
    gate = threading.Event()
    worker = threading.Thread(target=gate.wait)  # not a daemon: a normal exit would wait for it
    worker.start()
    try:
        try:
            minattention_cli.exit_without_teardown(3)
        except Stop:
            pass
        assert calls == [("sys.exit", 3)]
    finally:
        gate.set()
        worker.join()
    calls.clear()
    monkeypatch.setattr(threading, "enumerate", lambda: [threading.main_thread()])  # other tests' threads
    try:
        minattention_cli.exit_without_teardown(4)
    except Stop:
        pass
    assert calls == [("atexit", None), ("os._exit", 4)]


def test_the_console_script_tunes_the_collector_and_a_library_call_does_not(tmp_path):
    import gc

    import minattention_cli

    code = ("import atexit, gc, sys, minattention_cli\n"
            "atexit.register(lambda: print('GC', gc.get_threshold(), gc.get_freeze_count() > 0))\n"
            "sys.argv = ['minattention', 'config', '--template']\n"
            "minattention_cli.console()\n")
    env = dict(os.environ, PYTHONPATH=SRC + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("# minattention experiment configuration")
    assert proc.stdout.strip().splitlines()[-1] == "GC (50000, 20, 10) True"
    before = gc.get_threshold()
    assert minattention_cli.main(["config", "--template"]) == 0  # in this process: left alone
    assert gc.get_threshold() == before
