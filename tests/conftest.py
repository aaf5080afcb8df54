"""Shared fixtures: seeded randomness, one Gaussian ρ0, one Experiment 1 arm setup, one CLI
runner, configurations edited through the config API.

Every random number is seeded: NumPy generators take fixed seeds and hypothesis runs
derandomized (its examples are a fixed function of the test), so a failure reproduces.

Markers: ``slow`` marks the tests that start subprocesses or run whole experiments
(``pytest -m "not slow"`` is the quick loop).
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import minattention as ma
from minattention.experiments import config_to_toml, experiment_config, with_overrides
from minattention import _program_store

settings.register_profile(
    "minattention",
    derandomize=True,
    deadline=None,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("minattention")

#: Experiment 1 of the paper.
X_INIT = ma.paper.EXPERIMENT1_X_INIT
GOAL = ma.paper.EXPERIMENT1_GOAL
FIXTURES = Path(__file__).parent / "fixtures"


class Gaussian:
    """Minimal isotropic Gaussian ρ0 for tests (``sample`` + ``log_pdf``, nothing else): a user
    density that is not one of the library's classes."""

    def __init__(self, mean, std):
        self.mean = jnp.asarray(mean, jnp.float64)
        self.std = jnp.asarray(std, jnp.float64)

    def sample(self, key, num):
        return self.mean + self.std * jax.random.normal(key, (num, self.mean.shape[0]))

    def log_pdf(self, x):
        z = (x - self.mean) / self.std
        return -0.5 * jnp.sum(z**2, -1) - jnp.sum(jnp.log(self.std)) - 0.5 * self.mean.shape[0] * jnp.log(2 * jnp.pi)


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """After each test file: drop jax's in-memory compiled programs and trace caches.

    Each file compiles programs for its own shapes (particle counts, grids, solvers); kept for
    the whole session they made one ``make test`` process grow to 5.4 GB although no file alone
    needs more than 1.2 GB. A later file that needs a program again recompiles it (the
    persistent compilation cache makes that cheap). ``MINATTENTION_TEST_KEEP_CACHES=1`` keeps
    them (to measure the difference)."""
    yield
    if os.environ.get("MINATTENTION_TEST_KEEP_CACHES") != "1":
        jax.clear_caches()
        _program_store.clear_memory()  # the stored programs held in memory (their files stay)
        gc.collect()
        _return_freed_memory()


def _return_freed_memory() -> None:
    """glibc keeps freed heap pages; ``malloc_trim(0)`` hands them back (Linux only, else no-op)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded generator per test."""
    return np.random.default_rng(20240611)


@pytest.fixture(scope="session")
def arm_initial():
    """(arm, InitialLawResult) of Experiment 1: computed once for the whole session."""
    arm = ma.TwoLinkArm()
    return arm, ma.initial_law(arm, X_INIT, GOAL)


@pytest.fixture(scope="session")
def arm_problem(arm_initial):
    """``arm_problem(num_particles, seed)`` -> Experiment 1's AttentionProblem with that cloud."""
    arm, init = arm_initial
    cache = {}

    def make(num_particles: int = 32, seed: int = 0) -> ma.AttentionProblem:
        key = (num_particles, seed)
        if key not in cache:
            cache[key] = ma.AttentionProblem(arm, init.law.ts, ma.paper_arm_initial_density(X_INIT), GOAL,
                                             num_particles=num_particles, seed=seed)
        return cache[key]

    return make


@pytest.fixture
def write_config(tmp_path):
    """``write_config(name="cfg", experiment=1, **overrides)`` -> path of a TOML file of the shipped
    experiment with :func:`~minattention.experiments.with_overrides` applied."""

    def write(name: str = "cfg", experiment: int = 1, **overrides) -> Path:
        cfg = with_overrides(experiment_config(experiment), **overrides)
        path = tmp_path / f"{name}.toml"
        path.write_text(config_to_toml(cfg))
        return path

    return write


def run_cli(*args: str, timeout: float = 600, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m minattention.app.cli ARGS`` in a fresh process; returns the completed process
    (``returncode``, ``stdout``, ``stderr``)."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, "-m", "minattention.app.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=full_env)


class count_compilations:
    """Context manager counting XLA compilations inside it (``len(counter)``), from jax's own
    monitoring events: a public way to assert that a call reuses compiled programs."""

    def __enter__(self):
        self.durations = []

        def listener(event, duration, **_):
            if event == "/jax/core/compile/backend_compile_duration":
                self.durations.append(duration)

        self._listener = listener
        jax.monitoring.register_event_duration_secs_listener(listener)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self._listener)
        return False

    def __len__(self):
        return len(self.durations)


def coefficients(basis, K, v):
    """z = (C_K.ravel(), C_v.ravel()) with K ≈ Φ C_K, v ≈ Φ C_v (least squares; exact on the grid)."""
    pinv = jnp.asarray(np.linalg.pinv(np.asarray(basis)))
    return jnp.concatenate([jnp.einsum("bk,kmn->bmn", pinv, K).ravel(), (pinv @ v).ravel()])


def law_of_coefficients(basis, z, m: int, n: int):
    """(K, v) = (Φ C_K, Φ C_v) of z: the inverse of :func:`coefficients` on the basis's span."""
    basis = jnp.asarray(basis)
    nb = basis.shape[1]
    C_K, C_v = z[: nb * m * n].reshape(nb, m, n), z[nb * m * n:].reshape(nb, m)
    return jnp.einsum("kb,bmn->kmn", basis, C_K), basis @ C_v


def reference_jacobian(problem, basis, z):
    """Residuals r(z) of η and J = ∂r/∂z by plain ``jax.jacfwd`` through the whole rollout: the
    straightforward reference the library's sensitivity and fused paths are tested against."""
    from minattention.cost import evaluate_residuals

    m, n = problem.control_dim, problem.state_dim
    fn = lambda zz: evaluate_residuals(problem, *law_of_coefficients(basis, zz, m, n))
    return fn(z), jax.jacfwd(fn)(z)


def assert_fused_normal_equations_match(problem, K, v, basis, z, *, eta_rel: float = 1e-12):
    """The fused normal equations (η, Jᵀr, JᵀJ) at (K, v) = the law of ``z`` on ``basis`` equal
    those of :func:`reference_jacobian` (η to ``eta_rel``, Jᵀr and JᵀJ to 1e-9 relative, 1e-12
    of their largest entry absolute); returns (η, Jᵀr, JᵀJ) of the fused path."""
    from minattention.linearization import causal_segments, normal_equations

    eta, jtr, jtj = normal_equations(problem, K, v, jnp.asarray(basis), causal_segments(basis))
    r, J = reference_jacobian(problem, basis, z)
    jtr_ref, jtj_ref = J.T @ r, J.T @ J
    assert float(eta) == pytest.approx(float(jnp.sum(r**2)), rel=eta_rel)
    np.testing.assert_allclose(jtr, jtr_ref, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(jtr_ref))))
    np.testing.assert_allclose(jtj, jtj_ref, rtol=1e-9, atol=1e-12 * float(np.max(np.abs(jtj_ref))))
    return eta, jtr, jtj
