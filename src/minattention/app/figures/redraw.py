"""Redrawing a run folder's figures from its saved files, atomically."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from ..files import FolderError, load_run
from .helper import draw_steps, start_helper
from .plots import check_formats, figure_steps

__all__ = ["redraw_atomically"]


def redraw_atomically(folder: str | os.PathLike, *, gif: bool = True, formats: tuple[str, ...] = ("png", "pdf"),
                      figure_helper: bool | None = None, inputs=None) -> list[Path]:
    """Redraw the figures of a run folder: all into a temporary folder inside it, then moved over
    the old ones; a failure leaves the folder as it was. Returns the paths written.
    ``figure_helper``: as for :func:`minattention.app.run.run_experiment` (about half of the
    figures in a second process, started first so that its imports overlap the loading).
    ``inputs(result, law, cfg) -> {"figure_set", "data", "labels"}``: what the figure set needs
    beyond the files (:func:`minattention.app.run.figure_inputs`; default: the general set)."""

    formats = check_formats(formats)
    folder = Path(folder)
    helper = start_helper(figure_helper)
    try:
        return _redraw(folder, gif, formats, helper, inputs)
    finally:
        if helper is not None:
            helper.close()


def _redraw(folder: Path, gif: bool, formats: tuple[str, ...], helper, inputs) -> list[Path]:

    result, law, cfg = load_run(folder)
    tmp = Path(tempfile.mkdtemp(prefix=".redraw-", dir=folder))
    try:
        try:
            kwargs = {"result": result, "law": law, "cfg": cfg, "out_dir": tmp, "gif": gif, "formats": formats,
                      **(inputs(result, law, cfg) if inputs is not None else {})}
            drawn = draw_steps(figure_steps(**kwargs), lambda name: None, helper, kwargs)
        except KeyError as exc:
            raise FolderError(f"cannot redraw {str(folder)!r}: its saved files lack the entry {exc}; "
                              "they were written by another version or edited") from None
        except (TypeError, ValueError, IndexError) as exc:
            raise FolderError(f"cannot redraw {str(folder)!r} from its saved files: {type(exc).__name__}: {exc}") from None
        paths = []
        for p in drawn:
            target = folder / Path(p).name
            os.replace(p, target)
            paths.append(target)
        return paths
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
