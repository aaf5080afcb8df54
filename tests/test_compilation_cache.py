"""Persistent compilation cache (minattention._compilation_cache): folder rules, reuse across
processes with bit-identical results, and an unusable folder that does not break the import.

The cross-process tests run short child processes (subprocess, with timeouts); nothing here
asserts on timings.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from minattention import _compilation_cache as cc

SRC = str(Path(__file__).resolve().parents[1] / "src")
TIMEOUT = 300

# A child process: a jit-compiled rollout of the arm and the attention terms of its law; prints
# the folder in use, the bytes of the results (hex) and whether any warning was raised.
CHILD = r"""
import json, os, warnings
import numpy as np
if os.environ.get("CHILD_COMPILE_FIRST"):  # a program compiled before minattention is imported
    import jax
    jax.jit(lambda x: x + 1.0)(1.0)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import minattention as ma
    from minattention import _compilation_cache as cc
arm = ma.TwoLinkArm()
ts = np.linspace(0.0, 0.2, 9)
rng = np.random.default_rng(7)
K = -0.5 * np.abs(rng.standard_normal((ts.size, 2, 4)))
v = 0.1 * rng.standard_normal((ts.size, 2))
law = ma.AffineLaw(ts, K, v)
x0s = 0.01 * rng.standard_normal((16, 4))
res = ma.rollout(arm, law, x0s, with_log_density=True)
out = {
    "cache_dir": None if cc.cache_dir is None else str(cc.cache_dir),
    "warnings": [str(w.message) for w in caught],
    "states": np.asarray(res.states).tobytes().hex(),
    "controls": np.asarray(res.controls).tobytes().hex(),
    "logdet": np.asarray(res.log_density_change).tobytes().hex(),
}
print(json.dumps(out))
"""


def run_child(env_cache: str | None, *, home: Path | None = None, extra_env=None) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in (cc.ENV_VAR, "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME")}
    env["PYTHONPATH"] = SRC + os.pathsep + env.get("PYTHONPATH", "")
    if env_cache is not None:
        env[cc.ENV_VAR] = env_cache
    if home is not None:
        env["HOME"] = str(home)
    env.update(extra_env or {})
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]) | {"stderr": proc.stderr}


@pytest.fixture(scope="module")
def cache_off() -> dict:
    """The child's results with the cache turned off (run once for the module)."""
    return run_child("off")


@pytest.fixture(scope="module")
def first_run(tmp_path_factory) -> tuple[Path, dict]:
    """A child run into an empty cache folder: (its MINATTENTION_CACHE_DIR, its results)."""
    root = tmp_path_factory.mktemp("cache") / "jc"
    return root, run_child(str(root))


def entries(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir() if p.name.endswith("-cache")}


# ------------------------------------------------------------------------ folder resolution
def test_default_folder_is_xdg_cache_home_or_dot_cache():
    key = "KEY"
    assert cc.resolve_cache_dir({}, home="/h", key=key) == Path("/h/.cache/minattention/jax/KEY")
    assert cc.resolve_cache_dir({"XDG_CACHE_HOME": "/x/c"}, home="/h", key=key) == \
        Path("/x/c/minattention/jax/KEY")
    # XDG: a relative XDG_CACHE_HOME is invalid and ignored; an empty variable is unset
    assert cc.resolve_cache_dir({"XDG_CACHE_HOME": "rel"}, home="/h", key=key) == \
        Path("/h/.cache/minattention/jax/KEY")
    assert cc.resolve_cache_dir({cc.ENV_VAR: "", "XDG_CACHE_HOME": ""}, home="/h", key=key) == \
        Path("/h/.cache/minattention/jax/KEY")


def test_environment_variable_moves_the_folder_and_keeps_the_key():
    env = {cc.ENV_VAR: "/data/jc", "XDG_CACHE_HOME": "/x/c"}
    assert cc.resolve_cache_dir(env, home="/h", key="KEY") == Path("/data/jc/KEY")
    assert cc.resolve_cache_dir({cc.ENV_VAR: "~/jc"}, key="KEY") == Path(os.path.expanduser("~/jc/KEY"))
    rel = cc.resolve_cache_dir({cc.ENV_VAR: "jc"}, key="KEY")
    assert rel.is_absolute() and rel == Path(os.path.abspath("jc")) / "KEY"


@pytest.mark.parametrize("value", ["off", "OFF", "Off", "0", "none", "None", " off ", "false", "no"])
def test_environment_variable_turns_the_cache_off(value):
    assert cc.resolve_cache_dir({cc.ENV_VAR: value, "XDG_CACHE_HOME": "/x/c"}, home="/h") is None


def test_key_names_versions_architecture_and_cpu():
    x86 = "processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel Xeon\nflags\t\t: fpu sse2 avx2\n" \
          "cpu MHz\t\t: 2000.1\n\nprocessor\t: 1\nmodel name\t: Other\n"
    ident = cc.cpu_identity(x86, machine="x86_64")
    assert ident == "x86_64\nvendor_id=GenuineIntel\nmodel name=Intel Xeon\nflags=fpu sse2 avx2"
    # the clock speed is not part of the identity; the instruction set is
    assert cc.cpu_identity(x86.replace("2000.1", "3100.0"), machine="x86_64") == ident
    avx512 = cc.cpu_identity(x86.replace("avx2", "avx2 avx512f"), machine="x86_64")
    key = cc.cache_key("0.10.2", "0.10.2", identity=ident, machine="x86_64")
    assert key.startswith("jax0.10.2-jaxlib0.10.2-x86_64-") and len(key.rsplit("-", 1)[1]) == 12
    assert cc.cache_key("0.10.2", "0.10.2", identity=avx512, machine="x86_64") != key
    assert cc.cache_key("0.10.3", "0.10.2", identity=ident, machine="x86_64") != key
    assert cc.cache_key("0.10.2", "0.10.3", identity=ident, machine="x86_64") != key
    # without /proc/cpuinfo: the architecture and platform.processor()
    assert cc.cpu_identity("", machine="arm64", processor="arm") == "arm64\narm"
    # this process: a stable key
    assert cc.cache_key() == cc.cache_key()


# --------------------------------------------------------------------------- across processes
@pytest.mark.slow  # a child process
def test_second_process_loads_the_cache_and_results_are_bit_identical(first_run, cache_off):
    root, first = first_run
    folder = Path(first["cache_dir"])
    assert folder.parent == root and folder.name == cc.cache_key()
    written = entries(folder)
    assert written, "the first process wrote no cache entries"
    # the rollout is a stored program (minattention._program_store): its traced program sits in
    # programs/ and the executable compiled from it is an entry like any other
    assert any(p.name.startswith("minattention.simulate._rollout_traced-") for p in (folder / "programs").iterdir())
    assert any(name.startswith("jit_call-") for name in written), sorted(written)

    second = run_child(str(root))
    assert second["cache_dir"] == first["cache_dir"]
    # every program the second process needed was already there: it added no entry
    assert entries(folder) == written

    off = cache_off
    assert off["cache_dir"] is None
    for k in ("states", "controls", "logdet"):
        assert second[k] == first[k], k
        assert off[k] == first[k], k
    assert first["warnings"] == second["warnings"] == off["warnings"] == []


@pytest.mark.slow  # a child process
def test_default_folder_under_home_and_entries_do_not_depend_on_the_folder(tmp_path, first_run):
    res = run_child(None, home=tmp_path, extra_env={"CHILD_COMPILE_FIRST": "1"})
    folder = tmp_path / ".cache" / "minattention" / "jax" / cc.cache_key()
    assert res["cache_dir"] == str(folder)
    # the same programs have the same entry names in another folder, so a moved cache still hits
    # (the GPU-only XLA caches are off: on, their folder path would enter every key); and a
    # program compiled before the import does not keep the cache from being used
    other = entries(Path(first_run[1]["cache_dir"]))
    mine = entries(folder)
    assert other <= mine and all(name.startswith("jit__lambda-") for name in mine - other), mine - other


@pytest.mark.slow  # a child process
@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0,
                    reason="root can write to a read-only folder")
def test_read_only_folder_turns_the_cache_off_with_one_warning(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        res = run_child(str(ro / "jc"))
    finally:
        ro.chmod(0o700)
    assert res["cache_dir"] is None
    assert len(res["warnings"]) == 1 and "compilation cache off" in res["warnings"][0]


@pytest.mark.slow  # a child process
def test_unusable_folder_turns_the_cache_off_with_one_warning(tmp_path, cache_off):
    # a regular file where the folder should be: cannot be created, for root as well
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = run_child(str(blocker / "jc"))
    assert res["cache_dir"] is None
    assert len(res["warnings"]) == 1 and "compilation cache off" in res["warnings"][0], res["warnings"]
    # no further complaints from JAX when the programs compile, and the same results
    assert "compilation cache" not in res["stderr"], res["stderr"][-2000:]
    assert res["states"] == cache_off["states"] and res["logdet"] == cache_off["logdet"]


@pytest.mark.slow  # a child process
def test_a_users_own_jax_cache_folder_is_left_alone(tmp_path):
    mine = tmp_path / "mine"
    res = run_child(str(tmp_path / "jc"), extra_env={"JAX_COMPILATION_CACHE_DIR": str(mine)})
    assert res["cache_dir"] is None
    assert not (tmp_path / "jc").exists()
