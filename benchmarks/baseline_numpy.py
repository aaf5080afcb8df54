"""The straightforward implementation of η and its derivatives, against minattention's.

Baseline ("as Algorithm 2 reads"): plain NumPy and Python loops: for each particle, for each
grid interval, hold u_k = K_k x_k + v_k and take one RK4 step of the arm (the arithmetic of
``TwoLinkArm.dynamics``, one state at a time); the terminal cost, the state attention and the
time attention (default variant: density-weighted, total derivative du/dt, differences between
neighbouring grid points) summed in loops. Derivatives by forward finite differences in every
grid value of K and v (Z = (T+1)(mn + m) = 410 on the paper's grid): the gradient from Z + 1
evaluations of η, the Gauss–Newton normal equations (Jᵀr, JᵀJ) from a finite-difference
Jacobian of the residual vector (Z + 1 residual evaluations) and a NumPy matmul.

Library: the jitted η (``minattention.cost.evaluate``), its ``value_and_grad`` (reverse mode
through the particle rollouts) and ``minattention.linearization.normal_equations`` (the fused
scan of the state sensitivities into JᵀJ) in the solvers' grid variables z = (K, v) —
``minattention.Objective``, what the solvers call per evaluation — on the
identical problem (Experiment 1, the initial law, the same N particles). Checks: both give the
same η (relative difference ≤ 1e-9 asserted) and the finite-difference gradient and Jacobian
columns agree with the exact ones to finite-difference accuracy (reported).

Ratios are measured in the same run (the machine is shared; both sides see the same load).
Full mode times every finite-difference column; ``--quick`` times ``--columns`` of them
(spread over z) and extrapolates to Z (marked ``extrapolated``: the columns cost the same).
Full mode also times the baseline η at N = 256 to check that it is linear in N and projects a
whole Gauss–Newton solve (iterations × (normal equations + value evaluations)) for both.

Run: ``.venv/bin/python benchmarks/baseline_numpy.py [--quick] [--particles 16]``.
Writes ``benchmarks/results/baseline_numpy.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from _common import GOAL, RESULTS, X_INIT, NumpyArm, loadavg, machine_info, timed_call, timed_once, write_json


# ---------------------------------------------------------------------------------------------
# the straightforward implementation


class NumpyProblem:
    """η(K, v) of the default attention variant, by loops over particles and grid intervals."""

    def __init__(self, arm: NumpyArm, ts, x0s, goal, gamma, W, a_x, a_t) -> None:
        self.arm, self.ts, self.x0s = arm, np.asarray(ts), np.asarray(x0s)
        self.goal, self.gamma, self.W = np.asarray(goal), float(gamma), np.asarray(W)
        self.a_x, self.a_t = float(a_x), float(a_t)
        dts = np.diff(self.ts)
        self.weights = np.concatenate([dts[:1] / 2, (dts[:-1] + dts[1:]) / 2, dts[-1:] / 2])

    def trajectory(self, K, v, x0):
        """States [T+1, n] of one particle under the sampled-data law (RK4, u held)."""
        f = self.arm.dynamics
        ts = self.ts
        xs = [x0]
        x = x0
        for k in range(ts.size - 1):
            dt = ts[k + 1] - ts[k]
            u = K[k] @ x + v[k]
            k1 = f(x, u)
            k2 = f(x + 0.5 * dt * k1, u)
            k3 = f(x + 0.5 * dt * k2, u)
            k4 = f(x + dt * k3, u)
            x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            xs.append(x)
        return xs

    def residuals(self, K, v) -> np.ndarray:
        """Residuals r with ‖r‖² = η (terminal, state attention, time attention)."""
        N = self.x0s.shape[0]
        ts = self.ts
        W_sqrt = _psd_sqrt(self.W)
        r_terminal, r_time = [], []
        for x0 in self.x0s:  # per particle
            xs = self.trajectory(K, v, x0)
            e = self.arm.end_effector(xs[-1]) - self.goal
            r_terminal.append(np.sqrt(self.gamma / N) * (e @ W_sqrt))
            u_prev = K[0] @ xs[0] + v[0]
            for k in range(ts.size - 1):  # per interval: ∫‖du/dt‖² of u linear between grid points
                u_next = K[k + 1] @ xs[k + 1] + v[k + 1]
                r_time.append(np.sqrt(self.a_t / (N * (ts[k + 1] - ts[k]))) * (u_next - u_prev))
                u_prev = u_next
        r_state = [np.sqrt(self.a_x * self.weights[k]) * K[k].ravel() for k in range(ts.size)]
        return np.concatenate(r_terminal + r_state + r_time)

    def eta(self, K, v) -> float:
        N = self.x0s.shape[0]
        ts = self.ts
        terminal = time_att = 0.0
        for x0 in self.x0s:  # per particle
            xs = self.trajectory(K, v, x0)
            e = self.arm.end_effector(xs[-1]) - self.goal
            terminal += e @ self.W @ e
            for k in range(ts.size - 1):
                du = (K[k + 1] @ xs[k + 1] + v[k + 1]) - (K[k] @ xs[k] + v[k])
                time_att += du @ du / (ts[k + 1] - ts[k])
        state_att = sum(self.weights[k] * np.sum(K[k] ** 2) for k in range(ts.size))
        return self.gamma * terminal / N + self.a_x * state_att + self.a_t * time_att / N

    # -- finite differences in z = (K.ravel(), v.ravel())
    def split(self, z):
        T1, m, n = self.shape
        return z[: T1 * m * n].reshape(T1, m, n), z[T1 * m * n:].reshape(T1, m)

    def fd_gradient(self, z, columns, rel_step=1e-7):
        """Forward differences of η in the given coordinates of z: (η, partial derivatives)."""
        eta0 = self.eta(*self.split(z))
        out = np.empty(len(columns))
        for j, c in enumerate(columns):
            h = rel_step * max(1.0, abs(z[c]))
            zz = z.copy()
            zz[c] += h
            out[j] = (self.eta(*self.split(zz)) - eta0) / h
        return eta0, out

    def fd_jacobian(self, z, columns, rel_step=1e-7):
        """Forward differences of the residuals: (r [R], J columns [R, len(columns)])."""
        r0 = self.residuals(*self.split(z))
        out = np.empty((r0.size, len(columns)))
        for j, c in enumerate(columns):
            h = rel_step * max(1.0, abs(z[c]))
            zz = z.copy()
            zz[c] += h
            out[:, j] = (self.residuals(*self.split(zz)) - r0) / h
        return r0, out


def _psd_sqrt(W):
    val, vec = np.linalg.eigh(W)
    return (vec * np.sqrt(np.clip(val, 0, None))) @ vec.T


# ---------------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="time a subset of finite-difference columns and extrapolate")
    parser.add_argument("--particles", type=int, default=16)
    parser.add_argument("--columns", type=int, default=None, help="finite-difference columns timed (default all; 12 with --quick)")
    parser.add_argument("--gn-iterations", type=int, default=87,
                        help="iterations of the projected Gauss–Newton solve (87: Experiment 1, grid parametrisation)")
    parser.add_argument("--out", type=Path, default=RESULTS / "baseline_numpy.json")
    args = parser.parse_args()

    import jax

    import minattention as ma

    record: dict = {"machine": machine_info(), "loadavg_start": loadavg(), "quick": args.quick}
    print(f"# baseline_numpy: {record['machine']['cpu_model']}, {record['machine']['nproc']} CPUs, "
          f"jax {jax.__version__} ({jax.default_backend()}), load {record['loadavg_start']}", flush=True)

    arm = ma.TwoLinkArm()
    init = ma.initial_law(arm, X_INIT, GOAL)
    law = init.law
    N = args.particles
    problem = ma.AttentionProblem(arm, law.ts, ma.paper_arm_initial_density(X_INIT), GOAL, num_particles=N, seed=0)
    x0s = np.asarray(problem.particles)
    a = problem.attention_weight
    base = NumpyProblem(
        NumpyArm(arm.params), np.asarray(law.ts), x0s, GOAL, problem.terminal_weight,
        np.asarray(problem.terminal_matrix), a * problem.state_attention_weight, a * problem.time_attention_weight,
    )
    K, v = np.asarray(law.K), np.asarray(law.v)
    base.shape = K.shape
    z_np = np.concatenate([K.ravel(), v.ravel()])
    Z = z_np.size

    # -- library (scale 1: z is exactly (K.ravel(), v.ravel()))
    obj = ma.Objective(problem)
    z = obj.pack(law.K, law.v)
    assert np.allclose(np.asarray(z), z_np, rtol=0, atol=0), "library z is not (K.ravel(), v.ravel())"
    lib = {
        "value": timed_call(lambda: obj.value(z), reps=20, min_time=1.0),
        "value_and_grad": timed_call(lambda: jax.block_until_ready(obj.value_and_grad(z)), reps=10, min_time=1.0),
        "normal_equations": timed_call(lambda: obj.normal_equations(z), reps=5, min_time=1.0),
    }
    eta_lib, _, grad_lib = obj.value_and_grad(z)
    grad_lib = np.asarray(grad_lib)
    _, jtr_lib, jtj_lib = obj.normal_equations(z)
    r_lib, J_lib = obj.residuals_and_jacobian(z)

    # -- baseline η and residuals
    baseline_eta = timed_call(lambda: base.eta(K, v), reps=3, warmup=False)  # median of 3 (NumPy: nothing to compile)
    t_eta, c_eta = baseline_eta["median_s"], baseline_eta["cpu_s"]
    eta_np = base.eta(K, v)
    r_np = base.residuals(K, v)
    rel_eta = abs(eta_np - eta_lib) / abs(eta_lib)
    rel_res = abs(float(r_np @ r_np) - eta_lib) / abs(eta_lib)
    print(f"eta: numpy {eta_np:.15e}  library {eta_lib:.15e}  rel diff {rel_eta:.2e} (residual form {rel_res:.2e})")
    assert rel_eta <= 1e-9 and rel_res <= 1e-9, f"baseline and library disagree on eta: {rel_eta:.3e}"

    # -- baseline derivatives by forward differences
    ncol = args.columns if args.columns is not None else (12 if args.quick else Z)
    ncol = min(ncol, Z)
    columns = np.unique(np.linspace(0, Z - 1, ncol).round().astype(int))
    (eta_fd0, g_fd), t_grad, c_grad = timed_once(lambda: base.fd_gradient(z_np, columns))
    (r0, J_fd), t_jac, c_jac = timed_once(lambda: base.fd_jacobian(z_np, columns))
    extrap = len(columns) < Z
    per_col_grad = (t_grad - t_eta) / len(columns)
    per_col_jac = (t_jac - t_eta) / len(columns)
    t_grad_full = t_eta + Z * per_col_grad if extrap else t_grad
    c_grad_full = c_eta + Z * (c_grad - c_eta) / len(columns) if extrap else c_grad
    t_jac_full = t_eta + Z * per_col_jac if extrap else t_jac
    # JᵀJ of a full-size Jacobian, timed in NumPy (the straightforward matmul)
    J_full = np.zeros((r0.size, Z))
    J_full[:, columns] = J_fd
    _, t_jtj, _ = timed_once(lambda: (J_full.T @ J_full, J_full.T @ r0))
    t_ne_full = t_jac_full + t_jtj
    # accuracy of the finite differences against the exact derivatives
    g_err = float(np.linalg.norm(g_fd - grad_lib[columns]) / np.linalg.norm(grad_lib[columns]))
    J_err = float(np.linalg.norm(J_fd - J_lib[:, columns]) / np.linalg.norm(J_lib[:, columns]))
    print(f"finite differences ({len(columns)} of {Z} columns{', extrapolated' if extrap else ''}): "
          f"gradient rel err {g_err:.2e}, Jacobian rel err {J_err:.2e}")

    ratios = {
        "eta": t_eta / lib["value"]["median_s"],
        "eta_and_gradient": t_grad_full / lib["value_and_grad"]["median_s"],
        "normal_equations": t_ne_full / lib["normal_equations"]["median_s"],
        "eta_cpu": c_eta / lib["value"]["cpu_s"],
        "eta_and_gradient_cpu": c_grad_full / lib["value_and_grad"]["cpu_s"],
    }
    record.update({
        "problem": {"experiment": 1, "particles": N, "grid_points": int(K.shape[0]), "variables": Z,
                    "residuals": int(r_np.size), "seed": 0},
        "eta": {"numpy": eta_np, "library": eta_lib, "rel_diff": rel_eta, "rel_diff_residual_form": rel_res},
        "baseline": {
            "eta_s": t_eta, "eta_cpu_s": c_eta,
            "fd_columns_timed": int(len(columns)), "extrapolated": bool(extrap),
            "eta_and_gradient_s": t_grad_full, "eta_and_gradient_cpu_s": c_grad_full,
            "normal_equations_s": t_ne_full, "jtj_numpy_s": t_jtj,
            "fd_gradient_rel_err": g_err, "fd_jacobian_rel_err": J_err,
        },
        "library": lib,
        "ratios": ratios,
    })
    print(f"N = {N}: one eta:            numpy {t_eta * 1e3:10.1f} ms   library {lib['value']['median_s'] * 1e3:8.3f} ms   ratio {ratios['eta']:8.0f}x")
    print(f"N = {N}: eta + gradient:     numpy {t_grad_full:10.2f} s    library {lib['value_and_grad']['median_s'] * 1e3:8.3f} ms   ratio {ratios['eta_and_gradient']:8.0f}x")
    print(f"N = {N}: normal equations:   numpy {t_ne_full:10.2f} s    library {lib['normal_equations']['median_s'] * 1e3:8.3f} ms   ratio {ratios['normal_equations']:8.0f}x")

    # -- N = 256 (the benchmark's N): the baseline's η is linear in N; project a whole solve
    if not args.quick:
        N2 = 256
        p2 = problem.replace(num_particles=N2)
        base2 = NumpyProblem(base.arm, base.ts, np.asarray(p2.particles), GOAL, base.gamma, base.W, base.a_x, base.a_t)
        base2.shape = K.shape
        eta2, t_eta2, _ = timed_once(lambda: base2.eta(K, v))
        obj2 = ma.Objective(p2)
        z2 = obj2.pack(law.K, law.v)
        lib2 = {
            "value": timed_call(lambda: obj2.value(z2), reps=10, min_time=1.0),
            "value_and_grad": timed_call(lambda: jax.block_until_ready(obj2.value_and_grad(z2)), reps=5),
            "normal_equations": timed_call(lambda: obj2.normal_equations(z2), reps=3),
        }
        rel2 = abs(eta2 - obj2.value(z2)[0]) / abs(eta2)
        ne2_base = (Z + 1) * t_eta2 * (t_jac_full / ((Z + 1) * t_eta))  # FD Jacobian, scaled from N
        it = args.gn_iterations
        evals_per_iter = 240 / 87  # measured on Experiment 1 (value evaluations per GN iteration)
        proj_base = it * (ne2_base + evals_per_iter * t_eta2)
        proj_lib = it * (lib2["normal_equations"]["median_s"] + evals_per_iter * lib2["value"]["median_s"])
        record["n256"] = {
            "particles": N2, "eta_numpy_s": t_eta2, "eta_rel_diff": rel2,
            "eta_numpy_linear_in_N": t_eta2 / t_eta / (N2 / N),
            "library": lib2,
            "ratio_eta": t_eta2 / lib2["value"]["median_s"],
            "baseline_normal_equations_projected_s": ne2_base,
            "ratio_normal_equations_projected": ne2_base / lib2["normal_equations"]["median_s"],
            "gauss_newton_solve_projected": {"iterations": it, "numpy_s": proj_base, "library_s": proj_lib,
                                             "ratio": proj_base / proj_lib},
        }
        print(f"N = {N2}: one eta: numpy {t_eta2:.2f} s (x{t_eta2 / t_eta:.1f} of N = {N}), library "
              f"{lib2['value']['median_s'] * 1e3:.2f} ms, ratio {record['n256']['ratio_eta']:.0f}x; "
              f"projected GN solve ({it} it): numpy {proj_base / 3600:.2f} h vs library {proj_lib:.1f} s")

    record["loadavg_end"] = loadavg()
    write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
