"""The ``[system]`` table: which system an experiment runs, and loading a user's system.

::

    [system]
    name = "pendulum"            # "arm" (default) | "double_integrator" | "pendulum" | "cartpole"
                                 # | "unicycle" | "planar_quadrotor"
    # or a user's class:
    file = "my_system.py"        # path relative to the config file (or module = "pkg.mod")
    class = "MySystem"
    [system.params]              # keyword arguments of the constructor
    mass = 1.0

The arm takes its parameters from ``[arm]`` (the shipped experiment files), not from
``[system.params]``. Every problem is one :class:`~minattention.errors.ConfigError` line naming
the file and what is wrong: the file or class missing, a parameter the constructor does not
take, an object that is not a system, dynamics returning the wrong shape or not traceable by JAX.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from .._initial_law import resolve_output
from ..errors import ConfigError
from ..systems import LIBRARY, TwoLinkArm, validate_system

__all__ = ["SystemConfig", "parse_system", "load_system", "system_to_dict", "LIBRARY_NAMES"]

LIBRARY_NAMES = ("arm", "double_integrator", "pendulum", "cartpole", "unicycle", "planar_quadrotor")
_KEYS = ("name", "file", "module", "class", "params")


@dataclass(frozen=True)
class SystemConfig:
    """``[system]``: a library ``name`` or a user class (``file`` or ``module``, ``class_name``)
    with constructor keyword arguments ``params`` ((key, value) pairs; lists become tuples).
    ``file`` is stored resolved (absolute), so a saved configuration finds it again."""

    name: str | None = "arm"
    file: str | None = None
    module: str | None = None
    class_name: str | None = None
    params: tuple = ()

    @property
    def is_arm(self) -> bool:
        return self.name == "arm"

    @property
    def label(self) -> str:
        """``name``, or ``Class from file`` / ``Class from module``."""
        if self.name is not None:
            return self.name
        return f"{self.class_name} from {self.file or self.module}"


def _frozen(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_frozen(v) for v in value)
    if isinstance(value, Mapping):
        raise ConfigError("nested tables are not accepted as parameters")
    return value


def _thawed(value: Any) -> Any:
    return [_thawed(v) for v in value] if isinstance(value, tuple) else value


def parse_system(raw: Any, source: str) -> SystemConfig:
    """Validate a ``[system]`` mapping (the structure only; :func:`load_system` builds it)."""
    if raw is None:
        return SystemConfig()
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{source}: system = {raw!r}: expected a table [system] with keys {', '.join(_KEYS)}")
    bad = [k for k in raw if k not in _KEYS]
    if bad:
        raise ConfigError(f"{source}: unknown key {bad[0]!r} in [system]; accepted keys: {', '.join(_KEYS)}")
    for key in ("name", "file", "module", "class"):
        if key in raw and (not isinstance(raw[key], str) or not raw[key]):
            raise ConfigError(f"{source}: [system] {key} = {raw[key]!r}: expected a non-empty string")
    params = raw.get("params", {})
    if not isinstance(params, Mapping):
        raise ConfigError(f"{source}: [system] params = {params!r}: expected a table [system.params]")
    try:
        items = tuple(sorted((str(k), _frozen(v)) for k, v in params.items()))
    except ConfigError as exc:
        raise ConfigError(f"{source}: [system.params]: {exc}") from None
    name, file, module, cls = (raw.get(k) for k in ("name", "file", "module", "class"))
    if name is not None:
        if file or module or cls:
            raise ConfigError(f"{source}: [system] give either name (a library system) or file/module and class, not both")
        if name not in LIBRARY_NAMES:
            raise ConfigError(f"{source}: [system] name = {name!r}: expected one of {', '.join(map(repr, LIBRARY_NAMES))} "
                              "(or file/module and class for your own system)")
        if name == "arm" and items:
            raise ConfigError(f"{source}: [system.params]: the arm takes its parameters from the [arm] table")
        return SystemConfig(name=name, params=items)
    if not (file or module):
        raise ConfigError(f"{source}: [system] needs name = one of {', '.join(map(repr, LIBRARY_NAMES))}, "
                          "or file (or module) and class")
    if file and module:
        raise ConfigError(f"{source}: [system] give file or module, not both")
    if not cls:
        raise ConfigError(f"{source}: [system] {'file' if file else 'module'} = {(file or module)!r} needs class = "
                          "the name of the system class in it")
    if file:
        base = Path(source).parent if source not in ("<dict>", "command line") else Path.cwd()
        file = str((base / file).resolve()) if not Path(file).is_absolute() else file
    return SystemConfig(name=None, file=file, module=module, class_name=cls, params=items)


def system_to_dict(sc: SystemConfig) -> dict[str, Any]:
    """The ``[system]`` table as a dict (``class`` spelled as in the file)."""
    out: dict[str, Any] = {}
    for key, attr in (("name", "name"), ("file", "file"), ("module", "module"), ("class", "class_name")):
        if getattr(sc, attr) is not None:
            out[key] = getattr(sc, attr)
    out["params"] = {k: _thawed(v) for k, v in sc.params}
    return out


_CACHE: dict = {}


def _load_class(sc: SystemConfig, source: str):
    if sc.name is not None:

        return LIBRARY[sc.name], f"[system] name = {sc.name!r}"
    if sc.module:
        where = f"[system] module = {sc.module!r}"
        try:
            mod = importlib.import_module(sc.module)
        except Exception as exc:
            raise ConfigError(f"{source}: {where}: cannot import it ({type(exc).__name__}: {exc})") from None
    else:
        where = f"[system] file = {sc.file!r}"
        path = Path(sc.file)
        if not path.is_file():
            raise ConfigError(f"{source}: {where}: no such file")
        mod_name = f"_minattention_user_system_{abs(hash(str(path)))}"
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"{source}: {where}: not a Python file")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = mod  # dataclasses and pickling look their module up here
        try:
            spec.loader.exec_module(mod)
        except Exception as exc:
            sys.modules.pop(mod_name, None)
            raise ConfigError(f"{source}: {where} raised {type(exc).__name__} while loading: {exc}") from None
    cls = getattr(mod, sc.class_name, None)
    if cls is None:
        found = sorted(k for k, v in vars(mod).items() if isinstance(v, type) and v.__module__ == mod.__name__)
        raise ConfigError(f"{source}: {where} has no class {sc.class_name!r}"
                          + (f" (it defines: {', '.join(found)})" if found else " (it defines no class)"))
    if not callable(cls):
        raise ConfigError(f"{source}: {where}: {sc.class_name!r} is not a class")
    return cls, where


def _construct(cls, params: dict, sc: SystemConfig, source: str):
    name = getattr(cls, "__name__", sc.class_name or sc.name)
    try:
        sig = inspect.signature(cls)
    except (TypeError, ValueError):
        sig = None
    if sig is not None and not any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        accepted = [p.name for p in sig.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        for key in params:
            if key not in accepted:
                raise ConfigError(f"{source}: [system.params] {key} = {params[key]!r}: {name}() takes no parameter "
                                  f"{key!r}; it takes: {', '.join(accepted) or 'none'}")
    try:
        return cls(**params)
    except Exception as exc:
        raise ConfigError(f"{source}: [system.params]: {name}(**params) raised {type(exc).__name__}: {exc}") from None


def load_system(sc: SystemConfig, source: str, arm_params=None):
    """The system object of a ``[system]`` table, validated (one ConfigError line otherwise).

    Equal tables (and an unchanged file) give the same object within a process, so a
    configuration loaded twice shares compiled code.
    """

    if sc.is_arm:
        return TwoLinkArm(arm_params)
    mtime = Path(sc.file).stat().st_mtime_ns if sc.file and Path(sc.file).is_file() else None
    key = (sc, mtime)
    if key in _CACHE:
        return _CACHE[key]
    cls, where = _load_class(sc, source)
    params = {k: _thawed(v) for k, v in sc.params}
    obj = _construct(cls, params, sc, source)
    label = type(obj).__name__
    try:
        validate_system(obj)
    except (TypeError, ValueError) as exc:
        text = str(exc)
        if "lacks" in text:
            text = f"{label} is not a system: {text}"
        raise ConfigError(f"{source}: {where}: {text}") from None
    try:
        hash(obj)
    except TypeError:
        raise ConfigError(f"{source}: {where}: {label} is not hashable (systems are static arguments of compiled "
                          "code); use @dataclass(frozen=True) or a plain class") from None

    try:
        resolve_output(obj)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: {where}: {label}.{exc}") from None
    _CACHE[key] = obj
    return obj
