"""Traced programs kept on disk across processes, so a fresh process skips tracing and lowering.

JAX's persistent compilation cache (:mod:`minattention._compilation_cache`) skips XLA's compile
step, but its key is computed from the lowered module: every fresh process still traces and
lowers each program again (≈ 2.4 s of a second ``minattention reproduce --experiment 1``, most of
it in four programs: the Gauss–Newton normal equations, iLQR, the TV-LQR recursion and η). For
those programs :func:`stored_jit` keeps the traced, lowered program itself on disk with
:mod:`jax.export` (serialized StableHLO, JAX's supported format for exactly this), under a key
computed **without tracing**; a later process reads it and calls it. The XLA compile of the
program read back still goes through the compilation cache, so a second process neither traces,
lowers nor compiles these programs.

What the key holds (``program_key``): this module's format number; the jax, jaxlib, numpy and
Python versions; the platform and device kind; a digest of every ``.py`` file of the installed
minattention package (a program is the package's code: any edit is a new key); JAX's
trace-affecting settings and global flags; the function's name; the value of every static
argument and the pytree structure of the others (types and aux data, by value); and the shape,
dtype and weak type of every array. Its folder is the compilation cache's own, which already
names the jax/jaxlib versions and the CPU.

A value enters the key only where its meaning is fixed by what the key already holds:
numbers, strings, arrays (by their bytes), enums, containers of those, functions and classes of
minattention, jax or numpy referred to by name, and instances of minattention's classes (by
their full state, or their ``_program_key()`` where they define one). Anything else (a user's
own system, dynamics function, lambda or closure) makes the call **unkeyable**: it runs as a
plain ``jax.jit`` (compilation cache only), exactly as without the store. So do calls with
traced arguments (under ``vmap``/``grad``), with arrays committed to another device or under a
``jax.default_device``, and a program that cannot be exported. A stored file that cannot be read
(truncated, corrupt, another format) is replaced; a folder that cannot be written leaves the
program in memory. The store never
changes a result: a program read back is the same StableHLO, compiled by the same XLA (tested
bit for bit, in process and across processes).

Assumed: the minattention source on disk is what runs. A process that patches minattention's
functions at run time must turn the store off: ``MINATTENTION_PROGRAM_STORE=off`` (also ``0``,
``none``, ``false``, ``no``); ``MINATTENTION_CACHE_DIR=off`` turns off both. Files are
:mod:`pickle` payloads, trusted like the compilation cache's executables: the folder is the
user's own (created with mode 0700).
"""

from __future__ import annotations

import enum
import functools
import hashlib
import inspect
import logging
import os
import pickle
import sys
import types
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
from jax._src import config as _jax_config  # trace_context(): what jax.jit keys its traces on

from ._checks import _is_tracer
from ._compilation_cache import _OFF_VALUES
from ._io import atomic_write
from . import _compilation_cache
import jaxlib
from jax import export

__all__ = ["ENV_VAR", "stored_jit", "store_folder", "statistics", "program_key", "Unkeyable"]

ENV_VAR = "MINATTENTION_PROGRAM_STORE"
FORMAT = 1
_SUFFIX = ".program"
# Modules whose functions and classes a key may name: their code is fixed by the versions and
# the package digest in the key.
_NAMED_MODULES = ("minattention", "jax", "jaxlib", "numpy", "builtins", "collections", "typing")
# Global flags that do not change a traced program (where things are cached or logged).
_FLAGS_IGNORED = ("jax_compilation_cache", "jax_persistent_cache", "jax_log", "jax_explain",
                  "jax_debug_log", "jax_dump", "jax_include_debug_info", "jax_pprint")
_MAX_DEPTH = 64

_log = logging.getLogger("minattention.program_store")
_counts = {"loaded": 0, "exported": 0, "unstored": 0, "plain": 0}
_registered: dict[str, "_StoredFunction"] = {}


class Unkeyable(Exception):
    """A value whose meaning the key cannot pin down (the call then runs as a plain jit)."""


def statistics() -> dict[str, int]:
    """Counts in this process: programs ``loaded`` from disk, ``exported`` (traced and written),
    ``unstored`` (keyed but not exportable), and ``plain`` calls that took ``jax.jit``: store
    off, unkeyable, or traced arguments (under ``vmap``/``grad``, or a stored function called
    while another program is being traced)."""
    return dict(_counts)


# ------------------------------------------------------------------------------------ folder
@functools.lru_cache(maxsize=None)
def _folder_for(cache_dir: str | None, setting: str) -> Path | None:
    if cache_dir is None or setting.strip().lower() in _OFF_VALUES:
        return None
    return Path(cache_dir) / "programs"


def store_folder() -> Path | None:
    """The folder programs are stored in (``<compilation cache folder>/programs``), or None when
    the compilation cache or the store is off."""

    cache = _compilation_cache.cache_dir
    # the folder JAX actually uses (a test or user may have turned JAX's cache off since import)
    if cache is None or not jax.config.jax_compilation_cache_dir:
        return None
    return _folder_for(str(cache), os.environ.get(ENV_VAR, ""))


# --------------------------------------------------------------------------------------- key
_aval = getattr(jax, "typeof", None) or jax.core.get_aval  # jax.typeof: jax >= 0.6


@functools.lru_cache(maxsize=1)
def _default_device():
    return jax.devices()[0]


@functools.lru_cache(maxsize=1)
def _package_digest() -> str:
    """SHA-256 over the relative path and bytes of every ``.py`` file of the package."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


def _environment() -> str:
    """Versions, platform and JAX settings: what, besides the package, shapes a traced program."""

    device = _default_device()
    flags = sorted((k, v) for k, v in jax.config.values.items() if not k.startswith(_FLAGS_IGNORED))
    trace_context = [_describe(v) if not type(v).__name__ == "AxisEnv" else "AxisEnv"
                     for v in _jax_config.trace_context()]
    return repr((FORMAT, jax.__version__, jaxlib.__version__, np.__version__, sys.version_info[:3],
                 device.platform, getattr(device, "device_kind", ""), _package_digest(),
                 [(k, _describe(v)) for k, v in flags], trace_context))


_JITTED = type(jax.jit(abs))  # a jax.jit-wrapped function (jnp.sin is one): named like its function


def _named(obj: Any) -> str:
    """``module:qualname`` of a function or class that a key may name, else Unkeyable."""
    module = getattr(obj, "__module__", None) or ""
    qualname = getattr(obj, "__qualname__", None) or ""
    if not qualname or "<locals>" in qualname or "<lambda>" in qualname:
        raise Unkeyable(f"{obj!r} is local or anonymous")
    if module.split(".")[0] not in _NAMED_MODULES:
        raise Unkeyable(f"{module}.{qualname} is not minattention's, jax's or numpy's")
    return f"{module}:{qualname}"


def _state(obj: Any) -> list[tuple[str, Any]]:
    """The attributes of an instance (``__dict__`` and every ``__slots__`` entry)."""
    items = dict(getattr(obj, "__dict__", {}))
    for cls in type(obj).__mro__:
        slots = cls.__dict__.get("__slots__", ())
        for name in (slots,) if isinstance(slots, str) else slots:
            if name not in ("__dict__", "__weakref__") and hasattr(obj, name):
                items[name] = getattr(obj, name)
    return sorted(items.items())


def _describe(value: Any, depth: int = 0) -> Any:
    """A plain, process-independent description of ``value`` (nested tuples of str), or Unkeyable."""
    if depth > _MAX_DEPTH:
        raise Unkeyable("value nested too deeply (or cyclic)")
    d = depth + 1
    if value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return (type(value).__name__, repr(value))
    if isinstance(value, enum.Enum):
        return ("enum", _named(type(value)), value.name)
    if _is_tracer(value):
        raise Unkeyable("a traced value in the static part")
    if isinstance(value, (np.ndarray, np.generic, jax.Array)):
        arr = np.asarray(value)
        if arr.dtype == object:
            raise Unkeyable("an object array")
        return ("array", arr.dtype.str, arr.shape, hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest())
    if isinstance(value, np.dtype):
        return ("dtype", value.str)
    if isinstance(value, jax.tree_util.PyTreeDef):
        return ("treedef", _structure(value, d))
    if isinstance(value, (tuple, list)):
        head = type(value).__name__ if type(value) in (tuple, list) else _named(type(value))
        return (head, tuple(_describe(v, d) for v in value))
    if isinstance(value, (dict, frozenset, set)):
        items = value.items() if isinstance(value, dict) else ((v, None) for v in value)
        return (type(value).__name__,
                tuple(sorted((repr(_describe(k, d)), _describe(v, d)) for k, v in items)))
    if isinstance(value, functools.partial):
        return ("partial", _describe(value.func, d), _describe(value.args, d), _describe(value.keywords, d))
    if isinstance(value, types.MethodType):
        return ("method", _describe(value.__self__, d), _named(value.__func__))
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType, type, np.ufunc, _JITTED)):
        return ("named", _named(value))
    # an instance: only of minattention's own classes, by their key or their whole state
    name = _named(type(value))
    if not name.startswith("minattention"):
        raise Unkeyable(f"an instance of {name}")
    program_key = getattr(type(value), "_program_key", None)
    if program_key is not None:
        return ("instance", name, _describe(program_key(value), d))
    return ("instance", name, tuple((k, _describe(v, d)) for k, v in _state(value)))


def _structure(treedef: jax.tree_util.PyTreeDef, depth: int = 0) -> Any:
    """The pytree structure by value: node types by name, aux data described, children in order."""
    if depth > _MAX_DEPTH:
        raise Unkeyable("pytree nested too deeply")
    data = treedef.node_data()
    if data is None:
        return "*"
    node_type, aux = data
    return (_named(node_type), _describe(aux, depth + 1),
            tuple(_structure(child, depth + 1) for child in treedef.children()))


def program_key(name: str, static: tuple, treedef: jax.tree_util.PyTreeDef, avals: tuple) -> str:
    """SHA-256 (hex) of everything a program depends on (module docstring); Unkeyable if some
    part has no process-independent description."""
    text = repr((_environment(), name, _describe(static), _structure(treedef),
                 tuple((a.shape, str(a.dtype), a.weak_type) for a in avals)))
    return hashlib.sha256(text.encode()).hexdigest()


# ----------------------------------------------------------------------------------- files
def _read(path: Path, name: str, key: str):
    """(Exported, output treedef) from ``path``; None when missing or unusable."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        _log.debug("program store: cannot read %s (%s)", path, exc)
        return None
    try:
        payload = pickle.loads(data)
        if payload["format"] != FORMAT or payload["name"] != name or payload["key"] != key:
            raise ValueError("another program")

        return export.deserialize(bytearray(payload["exported"])), payload["out_tree"]
    except Exception as exc:  # noqa: BLE001 - a bad file is replaced, never fatal
        _log.debug("program store: %s is unusable (%s: %s); exporting again", path, type(exc).__name__, exc)
        return None


def _payload(name: str, key: str, exported, out_tree) -> bytes:
    """The file's bytes; raises where the program cannot be stored (a host callback, an output
    structure that does not pickle)."""
    return pickle.dumps({"format": FORMAT, "name": name, "key": key,
                         "exported": bytes(exported.serialize()), "out_tree": out_tree})


def _write(path: Path, data: bytes) -> None:
    """Atomically (:func:`minattention._io.atomic_write`); a folder that cannot be written is not
    an error."""
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        atomic_write(path, lambda f: f.write(data))
    except Exception as exc:  # noqa: BLE001 - not storing only costs the next process a trace
        _log.debug("program store: could not store %s (%s: %s)", path, type(exc).__name__, exc)


# ------------------------------------------------------------------------------- functions
_MISSING = object()



class _StoredFunction:
    """``jax.jit(fun, static_argnames=...)`` whose traced programs persist (module docstring)."""

    def __init__(self, fun: Callable, static_argnames: tuple[str, ...], name: str) -> None:
        self._fun = fun
        self.name = name
        self._signature = inspect.signature(fun)
        params = list(self._signature.parameters.values())
        if any(p.kind not in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) for p in params):
            raise TypeError(f"stored_jit: {name} must take named parameters (no *args, **kwargs or positional-only)")
        names = [p.name for p in params]
        unknown = set(static_argnames) - set(names)
        if unknown:
            raise TypeError(f"stored_jit: {name} has no parameters {sorted(unknown)}")
        self._jit = jax.jit(fun, static_argnames=static_argnames)
        self._static = tuple(n for n in names if n in static_argnames)
        self._dynamic = tuple(n for n in names if n not in static_argnames)
        # how the traced call passes each parameter (jax.grad and friends want positions)
        self._positional = tuple(p.name for p in params if p.kind is p.POSITIONAL_OR_KEYWORD)
        self._keyword = tuple(p.name for p in params if p.kind is p.KEYWORD_ONLY)
        self._memo: dict[Any, Any] = {}
        functools.update_wrapper(self, fun)

    def _program_key(self) -> str:
        return self.name  # in a key (a static argument): the program it names

    def clear(self) -> None:
        """Forget the programs held in memory (the files stay)."""
        self._memo.clear()

    def __call__(self, *args, **kwargs):
        folder = store_folder()
        # a chosen default device is left to jax.jit (a stored call places its arguments on devices()[0])
        if folder is None or jax.config.jax_default_device is not None:
            _counts["plain"] += 1
            return self._jit(*args, **kwargs)
        bound = self._signature.bind(*args, **kwargs)
        bound.apply_defaults()
        arguments = bound.arguments
        static = tuple(arguments[n] for n in self._static)
        leaves, treedef = jax.tree_util.tree_flatten(tuple(arguments[n] for n in self._dynamic))
        device = _default_device()
        for leaf in leaves:
            if _is_tracer(leaf) or (isinstance(leaf, jax.Array) and leaf.committed
                                    and next(iter(leaf.devices())) != device):
                _counts["plain"] += 1
                return self._jit(*args, **kwargs)
        avals = tuple(_aval(leaf) for leaf in leaves)
        memo_key = (_jax_config.trace_context(), treedef, static, avals)
        entry = self._memo.get(memo_key, _MISSING)
        if entry is _MISSING:
            entry = self._memo[memo_key] = self._prepare(folder, static, treedef, leaves, avals)
        if entry is None:
            _counts["plain"] += 1
            return self._jit(*args, **kwargs)
        call, out_tree = entry
        return jax.tree_util.tree_unflatten(out_tree, call(*leaves))

    def _prepare(self, folder: Path, static: tuple, treedef, leaves: list, avals: tuple):
        """(jitted call of the stored program, output treedef), or None: run as a plain jit."""
        try:
            key = program_key(self.name, static, treedef, avals)
        except Exception as exc:  # noqa: BLE001 - Unkeyable, or a value no description handles
            _log.debug("program store: %s runs as a plain jit (%s: %s)", self.name, type(exc).__name__, exc)
            return None
        path = folder / f"{self.name}-{key[:32]}{_SUFFIX}"
        found = _read(path, self.name, key)
        if found is not None:
            _counts["loaded"] += 1
            exported, out_tree = found
        else:
            try:
                exported, out_tree = self._export(static, treedef, leaves)
                data = _payload(self.name, key, exported, out_tree)
            except Exception as exc:  # noqa: BLE001 - e.g. a host callback: not exportable
                _log.debug("program store: %s cannot be stored (%s: %s)", self.name, type(exc).__name__, exc)
                _counts["unstored"] += 1
                return None
            _counts["exported"] += 1
            _write(path, data)
        # Every argument on the default device: without in_shardings the call lowers differently
        # for uncommitted (NumPy, fresh jnp) and committed (its own outputs) arguments, and mixing
        # them compiled every large program twice (measured: +4 s in a first process).
        placed = jax.sharding.SingleDeviceSharding(_default_device())
        return jax.jit(exported.call, in_shardings=placed), out_tree

    def _export(self, static: tuple, treedef, leaves: list):
        out = {}
        static_values = dict(zip(self._static, static))

        def flat(*flat_leaves):
            values = dict(zip(self._dynamic, jax.tree_util.tree_unflatten(treedef, flat_leaves)), **static_values)
            result = self._fun(*(values[n] for n in self._positional), **{n: values[n] for n in self._keyword})
            result_leaves, out["tree"] = jax.tree_util.tree_flatten(result)
            return tuple(result_leaves)

        flat.__name__ = flat.__qualname__ = self._fun.__name__

        exported = export.export(jax.jit(flat))(*leaves)
        return exported, out["tree"]


def stored_jit(fun: Callable | None = None, *, static_argnames: tuple[str, ...] | str = (),
               name: str | None = None):
    """``jax.jit`` with the traced program kept across processes (module docstring).

    Usable as ``@stored_jit`` or ``@stored_jit(static_argnames=(...))`` on a function of named
    parameters (no ``*args``, ``**kwargs`` or positional-only ones). ``name`` (default
    ``module.qualname``) names its files; one name per program.
    """
    if isinstance(static_argnames, str):
        static_argnames = (static_argnames,)

    def wrap(f: Callable) -> _StoredFunction:
        program_name = name or f"{f.__module__}.{f.__qualname__}"
        if program_name in _registered:
            raise ValueError(f"stored_jit: a program named {program_name!r} exists already")
        stored = _StoredFunction(f, tuple(static_argnames), program_name)
        _registered[program_name] = stored
        return stored

    return wrap if fun is None else wrap(fun)


def clear_memory() -> None:
    """Forget every stored function's programs held in memory (e.g. after ``jax.clear_caches``)."""
    for stored in _registered.values():
        stored.clear()
