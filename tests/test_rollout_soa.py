"""The structure-of-arrays rollout (``rollout(..., path="components")``, used for systems with
``_dynamics_components`` such as TwoLinkArm) against the generic vmap-of-scan rollout and against
the arm written with jnp.sin/cos; its pivoted log|det| against NumPy's slogdet."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import minattention as ma

from minattention import AffineLaw, TwoLinkArm, rollout
from minattention.simulate import has_components, log_abs_det_columns
from minattention.systems import LibmTrigArm


JnpTrigArm = LibmTrigArm  # the arm before the fast path: jnp.sin/cos dynamics, generic rollout only


def arm_case(rng, T=15, N=37):
    ts = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.02, T))])  # non-uniform grid
    K = -np.abs(rng.normal(scale=2.0, size=(T + 1, 2, 4)))
    v = rng.normal(scale=0.5, size=(T + 1, 2))
    x0s = np.concatenate([rng.uniform(-3, 3, (N, 2)), rng.normal(scale=2.0, size=(N, 2))], 1)
    return AffineLaw(ts, K, v), jnp.asarray(x0s)


@pytest.mark.parametrize("gravity", [0.0, 9.81])
@pytest.mark.parametrize("substeps", [1, 3])
def test_fast_rollout_equals_generic_and_jnp_trig_rollouts(rng, gravity, substeps):
    arm = TwoLinkArm(gravity=gravity)
    assert has_components(arm) and not has_components(JnpTrigArm(arm.params))
    law, x0s = arm_case(rng)
    fast = rollout(arm, law, x0s, substeps=substeps, with_log_density=True, path="components")
    generic = rollout(arm, law, x0s, substeps=substeps, with_log_density=True, path="generic")
    assert np.array_equal(np.asarray(rollout(arm, law, x0s, substeps=substeps).states), np.asarray(fast.states))
    old = rollout(JnpTrigArm(arm.params), law, x0s, substeps=substeps, with_log_density=True)
    public = rollout(arm, law, x0s, substeps=substeps, with_log_density=True)
    for other in (generic, old):
        for a, b in zip(fast, other):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    for a, b in zip(fast, public):  # the public rollout takes the fast path
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert fast.states.shape == (37, 16, 4) and fast.controls.shape == (37, 15, 2)
    assert fast.log_density_change.shape == (37, 16)
    assert np.ptp(np.asarray(fast.log_density_change[:, -1])) > 1e-3  # the volumes really differ
    no_ld = rollout(arm, law, x0s, substeps=substeps)
    assert no_ld.log_density_change is None
    np.testing.assert_array_equal(np.asarray(no_ld.states), np.asarray(fast.states))


def test_grad_through_fast_rollout_equals_generic(rng):
    arm = TwoLinkArm(gravity=9.81)
    law, x0s = arm_case(rng, T=8, N=5)

    def loss(path, v):  # the solver's use: states only (reverse mode through the log density
        # compiles for minutes and is not used)
        res = rollout(arm, AffineLaw(law.ts, law.K, v), x0s, path=path)
        return jnp.sum(res.states[:, -1] ** 2) + jnp.sum(jnp.sin(res.controls))

    g_fast = jax.grad(lambda v: loss("components", v))(law.v)
    g_gen = jax.grad(lambda v: loss("generic", v))(law.v)
    np.testing.assert_allclose(np.asarray(g_fast), np.asarray(g_gen), rtol=1e-11, atol=1e-11)
    assert np.max(np.abs(np.asarray(g_fast))) > 1e-3


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def testlog_abs_det_columns_equals_slogdet(n):
    rng = np.random.default_rng(100 + n)
    J = rng.normal(size=(500, n, n))
    J[:50] += 10.0 * np.eye(n)  # near the step maps' I + O(dt)
    J[50:100, 0, :] *= 1e-9  # a tiny leading row: pivoting is needed
    cols = [[jnp.asarray(J[:, i, j]) for i in range(n)] for j in range(n)]
    got = np.asarray(jax.jit(log_abs_det_columns)(cols))
    _, want = np.linalg.slogdet(J)
    assert np.all(np.abs(got - want) <= 1e-12 * np.maximum(1.0, np.abs(want)))
    singular = [[jnp.zeros(2) if i == 0 else jnp.ones(2) for i in range(n)] for _ in range(n)]
    assert np.all(np.isneginf(np.asarray(log_abs_det_columns(singular))))


def test_validation_is_remembered_per_system_and_failures_are_not():
    class Counting:
        state_dim, control_dim = 2, 1
        traces = 0

        def dynamics(self, x, u, t):
            Counting.traces += 1
            return jnp.stack([x[1], u[0] - x[0]])

    class Bad(Counting):
        def dynamics(self, x, u, t):
            return x[:1]

    law = AffineLaw.constant(np.linspace(0.0, 1.0, 5), np.zeros((1, 2)), np.ones(1))
    sys_ = Counting()
    first = rollout(sys_, law, np.ones((3, 2)))
    after_first = Counting.traces
    second = rollout(sys_, law, np.ones((3, 2)))
    assert Counting.traces == after_first  # no second validation trace, no recompilation
    np.testing.assert_array_equal(np.asarray(first.states), np.asarray(second.states))
    for _ in range(2):
        with pytest.raises(ValueError, match="must return shape"):
            rollout(Bad(), law, np.ones((3, 2)))


def test_subclass_overriding_dynamics_takes_the_generic_path(rng):
    """A user's TwoLinkArm subclass with other dynamics must not be integrated with the parent's
    _dynamics_components."""

    class Damped(TwoLinkArm):
        def __hash__(self):
            return hash(("Damped", self.params))

        def __eq__(self, other):
            return type(other) is Damped and other.params == self.params

        def dynamics(self, x, u, t=0.0):
            return super().dynamics(x, u, t) - jnp.concatenate([jnp.zeros(2), 3.0 * x[2:]])

    arm, damped = TwoLinkArm(), Damped()
    assert not has_components(damped) and has_components(arm)
    law, x0s = arm_case(rng, T=6, N=4)
    got = rollout(damped, law, x0s).states
    want = rollout(damped, law, x0s, path="generic").states
    with pytest.raises(ma.InputValueError, match="path='components' needs a system with _dynamics_components .* Damped has none"):
        rollout(damped, law, x0s, path="components")
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert np.max(np.abs(np.asarray(got) - np.asarray(rollout(arm, law, x0s).states))) > 1e-3
