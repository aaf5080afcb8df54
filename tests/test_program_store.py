"""The program store (minattention._program_store): traced programs kept on disk across processes.

What must hold: a program read back gives the plain ``jax.jit``'s bits; the key is by value and
changes with everything a program depends on (static values, structure, shapes, the package's
source, JAX's settings); values outside minattention, traced arguments and unusable files or
folders fall back to the plain jit, never to an error. The cross-process test runs short child
processes (subprocess, with timeouts); nothing here asserts on timings.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma
from minattention import _compilation_cache as cc
from minattention import _program_store as ps
from minattention.systems import LibmTrigArm

_ids = itertools.count()
SRC = str(Path(__file__).resolve().parents[1] / "src")
TIMEOUT = 600


def stored(fun, **kwargs):
    """A stored function with a name of its own (one name per program)."""
    return ps.stored_jit(fun, name=f"tests.{fun.__name__}.{next(_ids)}", **kwargs)


def _affine(A, x, *, power):
    return {"y": jnp.tanh(A @ x) ** power, "s": jnp.sum(x * x)}


_plain_affine = jax.jit(_affine, static_argnames=("power",))


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """The store's folder for this test (the process's own cache folder is left alone)."""
    path = tmp_path / "programs"
    monkeypatch.setattr(ps, "store_folder", lambda: path)
    return path


@pytest.fixture
def data(rng):
    return rng.standard_normal((5, 5)), rng.standard_normal(5)


def changed(before: dict) -> dict:
    now = ps.statistics()
    return {k: now[k] - before[k] for k in now if now[k] != before[k]}


def assert_same_bits(out, ref):
    assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(ref)
    for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(ref)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# ------------------------------------------------------------------------------ in one process
def test_a_program_is_stored_read_back_and_gives_the_plain_jits_bits(folder, data):
    A, x = data
    f = stored(_affine, static_argnames=("power",))
    ref = _plain_affine(A, x, power=3)

    before = ps.statistics()
    first = f(A, x, power=3)
    assert changed(before) == {"exported": 1}
    files = sorted(folder.glob("*.program"))
    assert len(files) == 1 and files[0].name.startswith(f.name + "-")
    assert_same_bits(first, ref)

    f(jnp.asarray(A), x, power=3)  # the same program for a jax array: held in memory
    assert changed(before) == {"exported": 1}

    f.clear()  # as a fresh process would: the program comes from the file, not a new trace
    before = ps.statistics()
    again = f(A, x, power=3)
    assert changed(before) == {"loaded": 1}
    assert_same_bits(again, ref)
    # its outputs (committed arrays) as inputs: one compiled program for both kinds of argument
    assert_same_bits(f(np.asarray(again["y"])[:, None] * A, x, power=3),
                     _plain_affine(np.asarray(again["y"])[:, None] * A, x, power=3))

    # a new static value, shape or dtype is a program (file) of its own
    f(A, x, power=2)
    f(A[:3, :3], x[:3], power=3)
    f(A.astype(np.float32), x.astype(np.float32), power=3)
    assert len(list(folder.glob("*.program"))) == 4


def test_a_bad_file_is_replaced_and_a_foreign_one_is_not_used(folder, data):
    A, x = data
    f = stored(_affine, static_argnames=("power",))
    ref = f(A, x, power=3)
    (path,) = folder.glob("*.program")
    good = path.read_bytes()
    for bad in (good[: len(good) // 2], b"", b"not a pickle"):
        path.write_bytes(bad)
        f.clear()
        before = ps.statistics()
        assert_same_bits(f(A, x, power=3), ref)
        assert changed(before) == {"exported": 1}
        f.clear()  # written again, whole: the next process reads it
        before = ps.statistics()
        assert_same_bits(f(A, x, power=3), ref)
        assert changed(before) == {"loaded": 1}
    # another program's file under this name (a renamed file, a hash collision): not used
    g = stored(_affine, static_argnames=("power",))
    g(A, x, power=2)
    (other,) = set(folder.glob("*.program")) - {path}
    path.write_bytes(other.read_bytes())
    f.clear()
    before = ps.statistics()
    assert_same_bits(f(A, x, power=3), ref)
    assert changed(before) == {"exported": 1}


def test_traced_arguments_unkeyable_statics_and_a_chosen_device_run_as_the_plain_jit(folder, data):
    A, x = data
    f = stored(_affine, static_argnames=("power",))
    xs = np.stack([x, 2 * x, -x])
    before = ps.statistics()
    batched = jax.vmap(lambda v: f(A, v, power=3)["y"])(xs)
    grad = jax.grad(lambda v: f(A, v, power=1)["s"])(x)
    assert changed(before) == {"plain": 2}
    np.testing.assert_array_equal(batched, jax.vmap(lambda v: _plain_affine(A, v, power=3)["y"])(xs))
    np.testing.assert_allclose(grad, 2 * x, rtol=1e-15)

    apply = stored(lambda v, fn: fn(v), static_argnames=("fn",))
    before = ps.statistics()
    np.testing.assert_array_equal(apply(x, fn=lambda v: 2 * v), 2 * x)
    assert changed(before) == {"plain": 1}

    with jax.default_device(jax.devices()[0]):  # a chosen default device: jax.jit places the call
        before = ps.statistics()
        assert_same_bits(f(A, x, power=3), _plain_affine(A, x, power=3))
        assert changed(before) == {"plain": 1}
    assert not folder.exists() or not list(folder.iterdir())


def test_a_folder_that_cannot_be_written_keeps_the_program_in_memory(tmp_path, monkeypatch, data):
    A, x = data
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(ps, "store_folder", lambda: blocker / "programs")  # mkdir fails
    f = stored(_affine, static_argnames=("power",))
    before = ps.statistics()
    assert_same_bits(f(A, x, power=3), _plain_affine(A, x, power=3))
    assert_same_bits(f(A, x, power=3), _plain_affine(A, x, power=3))
    assert changed(before) == {"exported": 1}


class _UsersPendulum:
    """A user's own system (a plain class of the test module): its code has no key."""

    state_dim, control_dim = 2, 1

    def dynamics(self, x, u, t=0.0):
        return jnp.stack([x[1], -jnp.sin(x[0]) + u[0]])


def test_a_users_own_system_runs_as_the_plain_jit(folder):
    ts = np.linspace(0.0, 0.1, 5)
    law = ma.AffineLaw(ts, -np.ones((5, 1, 2)), np.zeros((5, 1)))
    x0s = np.full((3, 2), 0.1)
    before = ps.statistics()
    res = ma.rollout(_UsersPendulum(), law, x0s)
    assert changed(before) == {"plain": 1}
    assert not folder.exists() or not list(folder.iterdir())
    # and the library's own system of the same shapes is stored
    arm_law = ma.AffineLaw(ts, np.zeros((5, 2, 4)), np.zeros((5, 2)))
    from minattention import simulate

    simulate._rollout_traced.clear()  # as in a fresh process (another test may hold this program)
    before = ps.statistics()
    ma.rollout(ma.TwoLinkArm(), arm_law, np.zeros((3, 4)))
    assert changed(before) == {"exported": 1}
    assert np.all(np.isfinite(res.states))


def test_a_program_that_cannot_be_serialized_runs_as_the_plain_jit(folder, data):
    A, x = data

    def with_callback(A, x):
        return jax.pure_callback(lambda v: np.asarray(v) * 2, jax.ShapeDtypeStruct(x.shape, x.dtype), A @ x)

    f = stored(with_callback)
    before = ps.statistics()
    np.testing.assert_allclose(f(A, x), 2 * (A @ x), rtol=1e-15)
    np.testing.assert_allclose(f(A, x), 2 * (A @ x), rtol=1e-15)
    assert changed(before) == {"unstored": 1, "plain": 2}
    assert not folder.exists() or not list(folder.iterdir())


def test_the_store_is_off_with_its_variable_or_without_the_compilation_cache(monkeypatch):
    assert ps._folder_for("/c/key", "") == Path("/c/key/programs")
    for value in ("off", "OFF", "0", "none", "false", "no", " off "):
        assert ps._folder_for("/c/key", value) is None
    assert ps._folder_for(None, "") is None
    if cc.cache_dir is not None:
        assert ps.store_folder() == Path(cc.cache_dir) / "programs"
    monkeypatch.setenv(ps.ENV_VAR, "off")
    assert ps.store_folder() is None


def test_stored_jit_refuses_what_it_cannot_call_and_a_second_program_of_one_name():
    with pytest.raises(TypeError, match="must take named parameters"):
        stored(lambda *args: args[0])
    with pytest.raises(TypeError, match=r"has no parameters \['nope'\]"):
        stored(_affine, static_argnames=("nope",))
    f = stored(_affine, static_argnames=("power",))
    with pytest.raises(ValueError, match="exists already"):
        ps.stored_jit(_affine, static_argnames=("power",), name=f.name)


# ---------------------------------------------------------------------------------------- keys
def _module_level_function(x):
    return x


class _TestsOwnClass:
    pass


@pytest.mark.parametrize("value, match", [
    (lambda x: x, "local or anonymous"),
    (_module_level_function, "not minattention's"),
    (_TestsOwnClass(), "_TestsOwnClass is not minattention's"),
    (np.array([object()]), "an object array"),
])
def test_values_from_outside_minattention_have_no_key(value, match):
    with pytest.raises(ps.Unkeyable, match=match):
        ps._describe(value)


def test_descriptions_are_by_value():
    assert ps._describe(ma.TwoLinkArm()) == ps._describe(ma.TwoLinkArm())
    assert ps._describe(ma.TwoLinkArm(gravity=9.81)) != ps._describe(ma.TwoLinkArm())
    assert ps._describe(LibmTrigArm()) != ps._describe(ma.TwoLinkArm())  # same state, other code
    assert ps._describe(np.arange(3.0)) == ps._describe(jnp.arange(3.0))
    assert ps._describe(np.arange(3.0)) != ps._describe(np.nextafter(np.arange(3.0), 3.0))  # to the last bit
    assert ps._describe((1, 2.0)) != ps._describe([1, 2.0]) != ps._describe((1.0, 2.0))
    assert ps._describe({"b": 1, "a": 2}) == ps._describe({"a": 2, "b": 1})
    assert ps._describe(jnp.sin) == ("named", "jax.numpy:sin")


def test_problems_that_share_compiled_code_share_a_key(arm_problem):
    a, b = arm_problem(16, 0), arm_problem(16, 1)  # other particles (leaves) and provenance
    structure = lambda p: ps._structure(jax.tree_util.tree_structure(p))
    assert structure(a) == structure(b)
    assert structure(a.replace(goal=a.goal + 0.01)) == structure(a)  # the goal is a leaf
    assert structure(a.replace(substeps=a.substeps + 1)) != structure(a)  # a static choice
    assert structure(a.replace(attention_domain="box")) != structure(a)


def test_the_key_changes_with_the_package_source_and_with_jax_settings(monkeypatch):
    treedef = jax.tree_util.tree_structure((np.ones(3),))
    avals = (jax.typeof(np.ones(3)),)
    key = ps.program_key("p", (), treedef, avals)
    assert ps.program_key("p", (), treedef, avals) == key
    assert ps.program_key("q", (), treedef, avals) != key
    assert ps.program_key("p", (2,), treedef, avals) != key
    assert ps.program_key("p", (), treedef, (jax.typeof(1.0),)) != key  # weak type
    with jax.numpy_rank_promotion("raise"):
        assert ps.program_key("p", (), treedef, avals) != key
    monkeypatch.setattr(ps, "_package_digest", lambda: "edited")
    assert ps.program_key("p", (), treedef, avals) != key


# --------------------------------------------------------------------------- across processes
CHILD = r"""
import json, numpy as np
import minattention as ma
from minattention import _program_store as ps
from minattention.paper import EXPERIMENT1_X_INIT, EXPERIMENT1_GOAL
arm = ma.TwoLinkArm()
init = ma.initial_law(arm, EXPERIMENT1_X_INIT, EXPERIMENT1_GOAL)
problem = ma.AttentionProblem(arm, init.law.ts, ma.paper_arm_initial_density(EXPERIMENT1_X_INIT),
                              EXPERIMENT1_GOAL, num_particles=16)
sol = ma.solve(problem, init.law, max_iterations=3)
print(json.dumps({"stats": ps.statistics(), "folder": str(ps.store_folder()),
                  "bits": [np.asarray(a).tobytes().hex() for a in (init.law.K, init.law.v, sol.law.K, sol.law.v)],
                  "cost": [float(c) for c in sol.eta_history]}))
"""


def run_child(cache: str, store: str = "") -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (cc.ENV_VAR, ps.ENV_VAR, "JAX_COMPILATION_CACHE_DIR")}
    env.update({"PYTHONPATH": SRC + os.pathsep + env.get("PYTHONPATH", ""), cc.ENV_VAR: cache, ps.ENV_VAR: store})
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # three child processes
def test_a_second_process_traces_none_of_the_stored_programs_and_gets_the_same_bits(tmp_path):
    cache = str(tmp_path / "jc")
    first = run_child(cache)
    programs = sorted(p.name.rsplit("-", 1)[0] for p in Path(first["folder"]).glob("*.program"))
    # the programs a solve spends its tracing on: iLQR, TV-LQR, the normal equations and η
    for name in ("minattention._ilqr._solve", "minattention.lqr._discrete",
                 "minattention._solve._objective._normal_equations_jit", "minattention._solve._objective._value"):
        assert name in programs, programs
    assert first["stats"]["exported"] == len(programs) and first["stats"]["loaded"] == 0

    second = run_child(cache)
    assert second["stats"]["exported"] == 0 and second["stats"]["loaded"] == len(programs)
    # nothing ran as a plain jit: every call on the arm had a key, and no stored program was
    # traced inside another (the first process's exports do that)
    assert second["stats"]["plain"] == 0 and second["stats"]["unstored"] == 0
    off = run_child(cache, store="off")
    assert off["stats"]["exported"] == off["stats"]["loaded"] == 0 and off["stats"]["plain"] > 0
    for other in (second, off):
        assert other["bits"] == first["bits"] and other["cost"] == first["cost"]
