"""The figure helper process: the same files as one process, a dead helper loses nothing, a
helper's error is raised again in the caller."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading

import pytest

from minattention.app.figures import helper as fh
from minattention.app.figures import plots
from minattention.app.run import figure_inputs

from test_plots import synthetic_run


def _kwargs(out, gif=True):
    result, law, cfg = synthetic_run()
    return {"result": result, "law": law, "cfg": cfg, "out_dir": out, "gif": gif, **figure_inputs(law, cfg)}


@pytest.fixture(scope="module")
def serial_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    kwargs = _kwargs(out)
    names = []
    paths = fh.draw_steps(plots.figure_steps(**kwargs), names.append)
    return out, names, paths


def test_two_processes_write_the_same_files_as_one(serial_files, tmp_path):
    serial_out, serial_names, serial_paths = serial_files
    kwargs = _kwargs(tmp_path)
    names, lines = [], []
    with fh.FigureHelper() as helper:
        paths = fh.draw_steps(plots.figure_steps(**kwargs), names.append, helper, kwargs, say=lines.append)
        assert helper.answered >= 1, "the helper drew at least one figure"
    assert lines == []
    assert sorted(names) == sorted(serial_names) and len(names) == 5
    assert [p.name for p in paths] == [p.name for p in serial_paths]  # in the order of the steps
    for path in paths:
        if path.suffix in (".png", ".gif"):  # PDFs carry a creation date
            assert path.read_bytes() == (serial_out / path.name).read_bytes(), path.name
    assert not list(tmp_path.glob("*.part*"))


class _DyingHelper:
    """A helper whose process ends while drawing its first figure."""

    alive = True

    def __init__(self):
        self.busy = None
        self.submitted = []

    def send_data(self, figure_kwargs):
        pass

    def submit(self, name):
        self.busy = name
        self.submitted.append(name)

    def answer(self):
        raise fh.HelperDied(f"the figure helper ended (exit code -9) while drawing {self.busy}")


def test_a_helper_that_dies_loses_only_its_figure(serial_files, tmp_path):
    kwargs = _kwargs(tmp_path)
    helper, names, lines = _DyingHelper(), [], []
    paths = fh.draw_steps(plots.figure_steps(**kwargs), names.append, helper, kwargs, say=lines.append)
    assert helper.submitted == ["arm.gif"]  # the last step, given back and drawn here
    assert sorted(names) == sorted(serial_files[1])
    assert {p.name for p in paths} == {p.name for p in serial_files[0].iterdir()}
    assert lines == ["the figure helper ended (exit code -9) while drawing arm.gif; "
                     "drawing the remaining figures in this process"]


def test_a_killed_helper_process_is_reported_as_dead(tmp_path):
    helper = fh.FigureHelper()
    helper.send_data(_kwargs(tmp_path, gif=False))
    os.kill(helper._process.pid, signal.SIGSTOP)  # it cannot draw before it is killed
    helper.submit("fig2")
    helper.kill()
    assert not helper.alive
    with pytest.raises(fh.HelperDied, match=r"the figure helper ended \(exit code -9\) while drawing fig2"):
        helper.answer()
    with pytest.raises(fh.HelperDied, match=r"the figure helper ended \(exit code -9\) before drawing fig3"):
        helper.submit("fig3")
    helper.close()
    assert not list(tmp_path.iterdir())


def test_an_error_in_the_helper_is_raised_again_in_the_caller(tmp_path):
    kwargs = _kwargs(tmp_path / "missing", gif=False)  # the helper writes into a folder that is not there
    steps = plots.figure_steps(**{**kwargs, "out_dir": tmp_path})  # this process's steps can write
    with fh.FigureHelper() as helper:
        with pytest.raises(FileNotFoundError) as info:
            fh.draw_steps(steps, lambda name: None, helper, kwargs)
    assert "in the figure helper, drawing" in str(info.value.__cause__)


def test_a_failure_here_ends_the_helper_before_it_is_raised(tmp_path):
    kwargs = _kwargs(tmp_path)
    steps = plots.figure_steps(**kwargs)

    def broken():
        raise ValueError("disk gone")

    steps[0] = (steps[0][0], broken)
    helper = fh.FigureHelper()
    with pytest.raises(ValueError, match="disk gone"):
        fh.draw_steps(steps, lambda name: None, helper, kwargs)
    assert not helper.alive  # killed, and the thread feeding it has ended
    assert not any(t.name == "minattention-figure-feeder" for t in threading.enumerate())
    helper.close()


def test_helper_wanted_follows_the_environment(monkeypatch):
    monkeypatch.setenv(fh.HELPER_ENV, "0")
    assert not fh.helper_wanted()
    monkeypatch.setenv(fh.HELPER_ENV, "1")
    monkeypatch.setattr(fh.os, "sched_getaffinity", lambda pid: {0})
    assert not fh.helper_wanted()
    monkeypatch.setattr(fh.os, "sched_getaffinity", lambda pid: {0, 1})
    assert fh.helper_wanted()


def test_the_helper_imports_neither_jax_nor_the_library():
    """Its imports run beside the solve: matplotlib and the plotting modules only."""
    code = fh._BARE_PACKAGE + "import minattention.app.figures.helper, minattention.app.figures.plots, minattention.app.figures.general\n" \
        "print(sorted(m.split('.')[0] for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'scipy')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=fh._child_env(), check=True)
    assert out.stdout.strip() == "[]"


def test_a_helper_that_cannot_start_leaves_one_process_to_draw(monkeypatch):
    def refuse(*args, **kwargs):
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(fh.subprocess, "Popen", refuse)
    lines = []
    assert fh.start_helper(True, lines.append) is None
    assert lines == ["figure helper not started ([Errno 11] Resource temporarily unavailable); "
                     "drawing the figures in this process"]
    assert fh.start_helper(False, lines.append) is None and len(lines) == 1  # not wanted: nothing tried


def test_close_ends_the_helper_process(tmp_path):
    helper = fh.FigureHelper()
    helper.close()
    assert helper._process.wait(timeout=60) == 0
