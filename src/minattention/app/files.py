"""Output folders of the command line: what a run folder holds, the policy for re-using one, the
lock held while a run writes it, and reading and redrawing its saved files safely.

Policy (see ``docs/troubleshooting.md``):

* ``--out`` must name a folder: ``''`` is refused (it would mean the current folder).
* A folder that already holds a run (``config.json``, ``result.json``, ``checkpoint.npz`` or
  ``law.npz``) is refused unless ``--resume`` (continue its checkpoint) or ``--overwrite`` (remove
  every file of the old run first: the files its ``result.json`` lists, the run's fixed files,
  its figures ``fig*.png``/``fig*.pdf``, ``arm.gif``, ``evaluate.json``/``evaluate.png`` and left-over
  temporary files; files that no run writes are kept). A sweep folder (``sweep.json`` or
  ``attention_sweep.json``) is treated the same way.
* While a run writes a folder it holds ``DIR/.minattention.lock`` (JSON: pid, host, start time,
  command). A second process is refused with the holder's PID; a lock whose process is gone
  (same host, PID not alive) is stale and taken over.
* ``plot`` reads ``result.json``/``law.npz``/``config.json`` with one-line errors naming the file,
  refuses a law with NaN/inf, and draws every figure into a temporary folder first: they replace
  the old figures only when all of them were drawn.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .._io import atomic_write
from ..errors import MinAttentionError

__all__ = [
    "FolderError", "LOCK_FILE", "RUN_MARKERS", "SWEEP_MARKERS", "check_out_argument", "previous_run_files",
    "claim_folder", "FolderLock", "read_result_json", "read_law_npz", "load_run", "RESULT_FILE", "LAW_FILE",
    "CONFIG_FILE", "CHECKPOINT_FILE", "LAW_KEYS", "EVALUATION_FILES", "write_json", "write_npz", "read_json", "read_law",
]

RESULT_FILE = "result.json"
LAW_FILE = "law.npz"
CONFIG_FILE = "config.json"
CHECKPOINT_FILE = "checkpoint.npz"
#: Keys law.npz always holds (the arm's runs also ``joint_goal``).
LAW_KEYS = ("t", "K", "v", "x", "u", "K0", "v0", "x0", "u0", "x_star", "u_star", "goal_state",
            "goal", "x_init", "eta", "particles", "particles0")
LOCK_FILE = ".minattention.lock"
#: Files whose presence means "this folder holds a run".
RUN_MARKERS = (CONFIG_FILE, RESULT_FILE, CHECKPOINT_FILE, LAW_FILE)
SWEEP_MARKERS = ("sweep.json", "attention_sweep.json")
#: The goal sweep's files and the attention sweep's (minattention.app.studies.attention.ATTENTION_SWEEP_FILES).
_SWEEP_FILES = ("sweep.json", "sweep.md", "sweep.png", "sweep.pdf", "attention_sweep.json", "attention_sweep.csv",
                "attention_sweep.md", "attention_sweep_laws.npz", "attention_sweep.png", "attention_sweep.pdf")
_HOOK_FILES = (".paused", ".continue")
#: What ``minattention evaluate`` writes into a run folder (:mod:`minattention.app.evaluate`); an
#: ``--overwrite`` removes them with the old run (they judged its law).
EVALUATION_FILES = ("evaluate.json", "evaluate.png")


class FolderError(MinAttentionError, ValueError):
    """An output or run folder that cannot be used as asked, or whose saved files are damaged
    (the CLI's exit status 2)."""


# ------------------------------------------------------------------------- JSON and npz files
def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if np.isfinite(f) else None  # JSON has no NaN/inf
    return value


def write_json(path: str | Path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically (NaN/inf become null)."""
    text = json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n"
    atomic_write(Path(path), lambda fh: fh.write(text.encode()))


def write_npz(path: str | Path, arrays: dict[str, Any]) -> None:
    """Write ``arrays`` to an ``.npz`` atomically."""
    atomic_write(Path(path), lambda fh: np.savez(fh, **{k: np.asarray(v) for k, v in arrays.items()}))


def read_json(path: str | Path) -> dict:
    """The JSON object of a run file (``result.json``, ``config.json``); one line naming the file
    when it is missing, not text, not JSON or not an object (:func:`read_result_json`, the one
    reader of these files)."""
    return read_result_json(path, what="run file")


def read_law(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a ``law.npz`` as a dict; one line naming the file when it is unreadable or
    holds NaN/inf (:func:`read_law_npz`, the one reader of these files)."""
    return read_law_npz(path)



# -------------------------------------------------------------------------------- the --out value
def check_out_argument(value: str | os.PathLike, option: str = "--out") -> Path:
    """``value`` as a Path; refuses the empty string (it would silently mean the current folder)."""
    if str(value).strip() == "":
        raise FolderError(f"{option} {str(value)!r} names no folder; give a folder path, e.g. {option} out/run1")
    return Path(value)


def _run_file_names(folder: Path, kind: str) -> set[str]:
    """Names in ``folder`` that a previous run (``kind`` "run" or "sweep") wrote."""
    names: set[str] = set()
    if not folder.is_dir():
        return names
    present = {p.name for p in folder.iterdir() if p.is_file()}
    if kind == "sweep":
        return present & set(_SWEEP_FILES)
    names |= present & set(RUN_MARKERS)
    try:  # the manifest of a finished run
        listed = json.loads((folder / RESULT_FILE).read_text()).get("files", [])
        names |= {n for n in listed if isinstance(n, str) and n == Path(n).name and n in present}
    except (OSError, ValueError, AttributeError, UnicodeDecodeError):
        pass
    for name in present:
        figure = name.startswith("fig") and name.rsplit(".", 1)[-1] in ("png", "pdf")
        leftover = name.endswith((".tmp", ".part")) or ".part." in name
        if figure or leftover or name.endswith(".gif") or name in _HOOK_FILES or name in EVALUATION_FILES:
            names.add(name)
    return names


def previous_run_files(folder: str | os.PathLike, kind: str = "run") -> list[str]:
    """The files of a previous run (or sweep) in ``folder`` (sorted names; empty if none)."""
    folder = Path(folder)
    markers = RUN_MARKERS if kind == "run" else SWEEP_MARKERS
    if not any((folder / m).is_file() for m in markers):
        return []
    return sorted(_run_file_names(folder, kind))


def claim_folder(folder: Path, *, resume: bool = False, overwrite: bool = False, kind: str = "run",
                 option: str = "--out") -> list[str]:
    """Apply the re-use policy to an existing ``folder`` (nothing is created here).

    Returns the names removed (``overwrite``). Raises :class:`FolderError` when the folder holds
    a previous run and neither ``resume`` nor ``overwrite`` was given.
    """
    if resume and overwrite:
        raise FolderError("--resume and --overwrite contradict each other; give one of them")
    FolderLock(folder).check_free()  # a run writing it right now: say so, not "holds a previous run"
    old = previous_run_files(folder, kind)
    if not old or resume:
        return []
    if not overwrite:
        shown = ", ".join(old[:4]) + (f" and {len(old) - 4} more" if len(old) > 4 else "")
        cont = "--resume to continue it, " if kind == "run" else ""
        raise FolderError(f"{option} {str(folder)!r} holds a previous {kind} ({shown}); pass --overwrite to "
                          f"replace it, {cont}or choose another folder")
    for name in old:
        try:
            (folder / name).unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise FolderError(f"--overwrite: cannot remove {str(folder / name)!r}: {exc.strerror or exc}") from None
    return old


# ---------------------------------------------------------------------------------------- lock
def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


class FolderLock:
    """``DIR/.minattention.lock`` held while a process writes ``DIR`` (a context manager).

    The lock file is created atomically with its content (written to a temporary file, then
    hard-linked into place, which fails if a lock exists). A lock of this host whose PID is not
    alive is stale and replaced; any other existing lock refuses with a :class:`FolderError`
    naming its holder.
    """

    def __init__(self, folder: str | os.PathLike, command: str = "") -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self.command = command
        self.held = False

    def _holder(self) -> dict[str, Any] | None:
        try:
            data = json.loads(self.path.read_text())
            return data if isinstance(data, dict) and isinstance(data.get("pid"), int) else None
        except (OSError, ValueError, UnicodeDecodeError):
            return None

    def check_free(self) -> None:
        """Raise the "in use" :class:`FolderError` if another live process holds the lock."""
        holder = self._holder()
        if holder is None or self.held:
            return
        if holder.get("host") == socket.gethostname() and not _pid_alive(holder["pid"]):
            return
        if holder["pid"] == os.getpid() and holder.get("host") == socket.gethostname():
            return  # ours (e.g. claim_folder inside run_config's lock)
        raise FolderError(self._in_use(holder))

    def _in_use(self, holder: dict) -> str:
        return (f"output folder {str(self.folder)!r} is in use by process {holder['pid']} on "
                f"{holder.get('host')} since {holder.get('started')} (lock {str(self.path)!r}); wait "
                "for it to finish or choose another folder (delete the lock only if that process is gone)")

    def acquire(self) -> "FolderLock":
        me = {"pid": os.getpid(), "host": socket.gethostname(),
              "started": time.strftime("%Y-%m-%d %H:%M:%S"), "command": self.command}
        fd, tmp = tempfile.mkstemp(prefix=".lock.", dir=self.folder)
        try:
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            for _ in range(3):
                try:
                    os.link(tmp, self.path)
                    self.held = True
                    return self
                except FileExistsError:
                    holder = self._holder()
                    stale = holder is None or (holder.get("host") == me["host"] and not _pid_alive(holder["pid"]))
                    if holder is not None and holder["pid"] == me["pid"] and holder.get("host") == me["host"]:
                        raise FolderError(f"{str(self.folder)!r} is already being written by this process") from None
                    if not stale:
                        raise FolderError(self._in_use(holder)) from None
                    try:
                        self.path.unlink()
                    except FileNotFoundError:
                        pass
            raise FolderError(f"cannot take the lock {str(self.path)!r}: another process keeps taking it")
        finally:
            os.unlink(tmp)

    def release(self) -> None:
        if not self.held:
            return
        holder = self._holder()
        if holder is not None and holder["pid"] == os.getpid():
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
        self.held = False

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> bool:
        self.release()
        return False


# ------------------------------------------------------------------------ reading saved files
def read_result_json(path: str | os.PathLike, what: str = "result.json") -> dict:
    """The JSON object in ``path``; one-line :class:`FolderError` naming the file otherwise."""
    path = Path(path)
    try:
        text = path.read_bytes().decode()
    except FileNotFoundError:
        raise FolderError(f"{str(path)!r} is missing") from None
    except OSError as exc:
        raise FolderError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise FolderError(f"{str(path)!r} is not a text file (expected the JSON of a {what})") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise FolderError(f"{str(path)!r} is not valid JSON ({exc}); the file is damaged or truncated") from None
    if not isinstance(data, dict):
        raise FolderError(f"{str(path)!r} holds a JSON {type(data).__name__}, expected an object (a {what})")
    return data


def read_law_npz(path: str | os.PathLike, required: Iterable[str] = ()) -> dict[str, np.ndarray]:
    """The arrays of a ``law.npz``: one-line :class:`FolderError` naming the file when it is
    unreadable, truncated, lacks a ``required`` array, or holds NaN/inf."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise FolderError(f"{str(path)!r} is missing") from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise FolderError(f"{str(path)!r} is unreadable or truncated ({type(exc).__name__}: {exc}); "
                          "rerun the experiment to rewrite it") from None
    missing = [k for k in required if k not in arrays]
    if missing:
        raise FolderError(f"{str(path)!r} lacks the array(s) {', '.join(missing)}; it is not a law.npz of this version")
    bad = {k: int(a.size - np.count_nonzero(np.isfinite(a))) for k, a in arrays.items()
           if np.issubdtype(a.dtype, np.number) and not np.all(np.isfinite(a))}
    if bad:
        worst = ", ".join(f"{k!r} ({n})" for k, n in list(bad.items())[:3])
        raise FolderError(f"{str(path)!r} holds NaN/inf values in {worst}; a law must be finite: rerun the "
                          "experiment to rewrite it")
    return arrays


def load_run(folder: str | os.PathLike) -> tuple[dict, dict[str, np.ndarray], dict]:
    """(result, law arrays, config) of a run folder, each checked (see the readers above)."""
    folder = Path(folder)
    result = read_result_json(folder / RESULT_FILE)
    law = read_law_npz(folder / LAW_FILE, required=LAW_KEYS)
    cfg_path = folder / CONFIG_FILE
    if cfg_path.exists():
        cfg = read_result_json(cfg_path, what="run's configuration")
    elif isinstance(result.get("config"), dict):
        cfg = result["config"]
    else:
        raise FolderError(f"{str(cfg_path)!r} is missing and {str(folder / RESULT_FILE)!r} holds no 'config'")
    return result, law, cfg
