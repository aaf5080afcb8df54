"""Persistent compilation cache: compiled XLA programs are kept on disk across processes.

A fresh process spends most of a short run compiling (11–13 s of ``minattention reproduce
--experiment 1``'s 15–25 s on a 2-core machine). Importing minattention therefore turns on JAX's
own persistent compilation cache (``jax_compilation_cache_dir``), so a second process loads the
executables instead of compiling them again. See ``docs/compilation-cache.md``.

Where:

* default: ``$XDG_CACHE_HOME/minattention/jax/<key>`` (``~/.cache/minattention/jax/<key>`` when
  ``XDG_CACHE_HOME`` is unset or not absolute);
* ``MINATTENTION_CACHE_DIR=/some/path``: ``/some/path/<key>``;
* ``MINATTENTION_CACHE_DIR=off`` (or ``0``, ``none``, ``false``, ``no``, any case): no cache;
* if JAX's own ``jax_compilation_cache_dir`` is already set (``JAX_COMPILATION_CACHE_DIR`` or a
  ``jax.config.update`` before ``import minattention``), minattention leaves JAX's settings alone.

``<key>`` names the jax and jaxlib versions and the CPU (architecture plus a short hash of the CPU
model and instruction-set flags), e.g. ``jax0.10.2-jaxlib0.10.2-x86_64-3f9a0c1d2e4b``. JAX's own
entry key already covers the program, jaxlib version, backend, XLA flags and compile options, but
on CPU not the host's instruction set: XLA:CPU compiles for the CPU it runs on (AVX-512 etc.), so
a cache folder shared between machines (a network home directory) could otherwise hand one CPU
code built for another. The jax version is in the folder name too (JAX's key has only jaxlib's),
which also lets an old version's entries be deleted as one folder.

A folder that cannot be created or written is never fatal: the cache is off for the process and
one warning says why.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Mapping

__all__ = [
    "ENV_VAR",
    "cache_key",
    "configure",
    "cpu_identity",
    "default_cache_root",
    "resolve_cache_dir",
]

ENV_VAR = "MINATTENTION_CACHE_DIR"
_OFF_VALUES = frozenset({"off", "0", "none", "false", "no"})

# /proc/cpuinfo fields naming what XLA:CPU compiles for: the model and its instruction-set flags
# (x86), or the implementer/part and features (ARM). Fields that change without the instruction
# set changing (MHz, microcode, bugs, bogomips, core ids) are left out.
_CPUINFO_FIELDS = (
    "vendor_id", "cpu family", "model", "model name", "flags",
    "CPU implementer", "CPU architecture", "CPU variant", "CPU part", "Features",
)


def default_cache_root(environ: Mapping[str, str] | None = None, home: str | None = None) -> Path:
    """``$XDG_CACHE_HOME/minattention/jax``, or ``~/.cache/minattention/jax`` (XDG: a relative
    ``XDG_CACHE_HOME`` is invalid and ignored)."""
    env = os.environ if environ is None else environ
    xdg = env.get("XDG_CACHE_HOME", "")
    if xdg and os.path.isabs(xdg):
        base = Path(xdg)
    else:
        base = Path(home if home is not None else os.path.expanduser("~")) / ".cache"
    return base / "minattention" / "jax"


def resolve_cache_dir(environ: Mapping[str, str] | None = None, home: str | None = None,
                      key: str | None = None) -> Path | None:
    """The cache folder these environment variables select, or None when the cache is off.

    Pure: reads ``environ`` (default ``os.environ``) and nothing on disk. ``key`` defaults to
    :func:`cache_key` of this process.
    """
    env = os.environ if environ is None else environ
    value = env.get(ENV_VAR, "").strip()
    if value.lower() in _OFF_VALUES:
        return None
    if value:
        root = Path(os.path.expandvars(os.path.expanduser(value)))
        if not root.is_absolute():
            root = Path(os.path.abspath(root))
    else:
        root = default_cache_root(env, home)
    return root / (cache_key() if key is None else key)


def _cpuinfo_text() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError:
        return ""


def cpu_identity(cpuinfo: str | None = None, machine: str | None = None,
                 processor: str | None = None) -> str:
    """The string hashed into the cache key for the host CPU: the architecture and the first
    processor's model and instruction-set fields from ``/proc/cpuinfo`` (where there is one;
    elsewhere ``platform.processor()``)."""
    text = _cpuinfo_text() if cpuinfo is None else cpuinfo
    parts = [platform.machine() if machine is None else machine]
    found = {}
    for line in text.splitlines():
        if not line.strip():
            if found:
                break  # first processor block only
            continue
        name, sep, value = line.partition(":")
        name = name.strip()
        if sep and name in _CPUINFO_FIELDS and name not in found:
            found[name] = " ".join(value.split())
    if found:
        parts += [f"{name}={found[name]}" for name in _CPUINFO_FIELDS if name in found]
    else:
        parts.append(platform.processor() if processor is None else processor)
    return "\n".join(parts)


def cache_key(jax_version: str | None = None, jaxlib_version: str | None = None,
              identity: str | None = None, machine: str | None = None) -> str:
    """Folder name ``jax<v>-jaxlib<v>-<arch>-<12 hex digits of the CPU identity's SHA-256>``."""
    if jax_version is None or jaxlib_version is None:
        import jax  # here: in configure's try, so a failing cache setup never breaks the import
        import jaxlib  # here: as jax above

        jax_version = jax.__version__ if jax_version is None else jax_version
        jaxlib_version = jaxlib.__version__ if jaxlib_version is None else jaxlib_version
    arch = platform.machine() if machine is None else machine
    ident = cpu_identity(machine=arch) if identity is None else identity
    digest = hashlib.sha256(ident.encode("utf-8")).hexdigest()[:12]
    return f"jax{jax_version}-jaxlib{jaxlib_version}-{arch or 'unknown'}-{digest}"


def _usable(path: Path) -> str | None:
    """None when ``path`` can be created and written; otherwise the reason it cannot."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return f"{type(exc).__name__}: {exc.strerror or exc}"
    except ValueError as exc:
        return f"{type(exc).__name__}: {exc}"
    return None


def _warn(message: str) -> None:
    """One warning, on one line (attributed to "minattention", so no source line follows it).

    Under ``-W error`` the warning would be an exception; the import must not fail over a cache,
    so the message is then printed to stderr instead."""
    try:
        warnings.warn_explicit(message, RuntimeWarning, "minattention", 0, module="minattention")
    except Warning:
        print(f"minattention: RuntimeWarning: {message}", file=sys.stderr)


def _enable(path: Path) -> None:
    import jax  # here: in configure's try, so a failing cache setup never breaks the import

    # Cache every program: minattention compiles many small ones (JAX's defaults skip programs
    # that compile in under 1 s, which is nearly all of them).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    # The extra XLA caches are GPU-only (autotuning, kernels); enabled, their folder path enters
    # every entry's key through the compile options, so a moved cache would never hit.
    if "JAX_PERSISTENT_CACHE_ENABLE_XLA_CACHES" not in os.environ:
        jax.config.update("jax_persistent_cache_enable_xla_caches", "none")
    jax.config.update("jax_compilation_cache_dir", str(path))
    # If something was compiled before ``import minattention``, JAX has already decided that this
    # process has no cache; start its bookkeeping again so that the folder is used.
    from jax.experimental.compilation_cache import compilation_cache as _cc  # here: as jax above

    _cc.reset_cache()


def configure(environ: Mapping[str, str] | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in :func:`resolve_cache_dir`'s folder.

    Returns the folder in use, or None (cache off, unusable folder, or JAX's cache folder was
    already configured by the user, which is then left as it is). Never raises; an unusable
    folder gives one warning and no cache.
    """
    problem = None
    path = None
    try:
        import jax  # here: in configure's try, so a failing cache setup never breaks the import

        if jax.config.jax_compilation_cache_dir:
            return None  # the user configured JAX's cache directly
        path = resolve_cache_dir(environ)
        if path is None:
            return None
        reason = _usable(path)
        if reason is not None:
            problem = (f"compilation cache off, cannot use {str(path)!r} ({reason}); "
                       f"set {ENV_VAR} to a writable folder or to 'off'")
        else:
            _enable(path)
    except Exception as exc:  # noqa: BLE001 - a cache problem must never break the import
        problem = f"compilation cache off ({type(exc).__name__}: {exc})"
        try:
            import jax  # here: in configure's try, so a failing cache setup never breaks the import

            jax.config.update("jax_compilation_cache_dir", None)
        except Exception:  # noqa: BLE001
            pass
    if problem is not None:
        _warn(problem)
        return None
    return path


cache_dir = configure()
"""The folder this process's compiled programs are cached in (None: no cache)."""
