"""Benchmark: sindyjax.refine against SciPy least_squares + solve_ivp, and its design choices.

Part 1 (``refine.json``). The same multiple-shooting problem, side by side: a 1% state-noise
flight without derivatives, the one-step integral STLSQ start, the paper's 16 free
coefficients plus each window's 12 initial states, the same scaled unknowns, residuals and
windows. SciPy: ``scipy.optimize.least_squares`` (TRF, finite-difference Jacobian with the
block ``jac_sparsity`` a careful user would pass, which groups the initial-state columns of
different windows) over rollouts by ``scipy.integrate.solve_ivp`` (RK45, one call per sample
interval: the input is held on each interval). sindyjax: :func:`sindyjax.refine` with its
defaults. Reported: wall time of each to its final loss (sindyjax with and without the
one-off compilation), both final losses, the speed ratio, and the time sindyjax needs to get
below SciPy's final loss.

Part 2 (``refine_adjoint.json``). Time of one evaluation of the per-window Jacobians (what
each LM iteration needs) for forward mode (``diffrax.ForwardMode`` + ``jax.jacfwd``) against
reverse mode (``RecursiveCheckpointAdjoint`` + ``jax.jacrev``), for the three zero-order-hold
implementations (``zoh="step"``, ``"interval"``, ``"window"``), and the time of a whole refine
with the two LM linear solvers (``"normal"`` vs ``"qr"``).

Run: ``python benchmarks/bench_refine.py`` (``SINDYJAX_SMALL=1`` for a quick
run on a shorter flight; ``--part1`` reruns only the SciPy comparison).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402
from scipy.sparse import lil_matrix  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _machine import RESULTS, write_result  # noqa: E402

import sindyjax as sj  # noqa: E402
from sindyjax.model import _refine as R  # noqa: E402
from sindyjax.model import (  # noqa: E402
    _rollout,
    _shooting,
    coefficient_errors,  # noqa: E402
)
from sindyjax.quadcopter import FlightConfig, paper_mask, true_xi  # noqa: E402

SMALL = os.environ.get("SINDYJAX_SMALL") == "1"
LIB = sj.quadcopter.paper_library()
N = 401 if SMALL else 801
WINDOW = 100 if SMALL else 200
LOADED = (
    "The machine was shared with other jobs running tests and benchmarks at the same "
    "time (2 cores): absolute times are inflated and noisy; both sides of each ratio ran in "
    "the same process, interleaved."
)


def np_features(x, b):
    s4, c4, s5, c5, s6, c6 = (
        np.sin(x[3]),
        np.cos(x[3]),
        np.sin(x[4]),
        np.cos(x[4]),
        *(
            np.sin(x[5]),
            np.cos(x[5]),
        ),
    )
    p, q, r = x[9], x[10], x[11]
    return np.array(
        [
            1.0,
            x[6],
            x[7],
            x[8],
            p,
            q,
            r,
            b[0] * (s4 * s6 + c4 * c6 * s5),
            b[0] * (c4 * s6 - c6 * s4 * s5),
            b[0] * c5 * c6,
            b[1],
            q * r,
            b[2],
            p * r,
            b[3],
            p * q,
        ]
    )


def make_problem(seed=0):
    clean = sj.quadcopter.simulate(jax.random.key(seed), config=FlightConfig(n_samples=N))
    noisy = sj.add_noise(jax.random.key(seed + 1000), clean, state=0.01)
    flight = sj.Flight(noisy.t, noisy.x, noisy.beta)
    start = sj.fit(
        flight, LIB, sj.STLSQ(1e-3), mask=paper_mask(), derivative_options={"form": "difference"}
    ).xi
    return flight, start


class _OutOfBudget(Exception):
    pass


SCIPY_BUDGET_S = 300 if SMALL else 1200


class ScipyShooting:
    """The same residuals as sindyjax.refine (scaled unknowns), in NumPy/SciPy."""

    def __init__(self, flight, start, mask, window, rtol=1e-8, atol=1e-10):
        w = _rollout.make_windows(flight, window)
        self.x = np.asarray(w.x)
        self.u = np.asarray(w.u)
        self.dt = np.asarray(w.dt)
        self.sigma = np.asarray(w.sigma)
        self.rows, self.cols = np.nonzero(mask)
        s = np.asarray(start)[self.rows, self.cols]
        self.scale = np.where(s != 0, np.abs(s), 1.0)
        self.start = np.where(mask, np.asarray(start), 0.0)
        self.k = self.rows.size
        self.nw, self.L, self.n = self.x.shape
        self.rtol, self.atol = rtol, atol
        self.n_eval = 0
        self.budget_s = np.inf
        self.t_start = time.perf_counter()
        self.best = (np.inf, None, None)  # (loss, time, unknowns)

    def xi(self, p):
        xi = self.start.copy()
        xi[self.rows, self.cols] += self.scale * p[: self.k]
        return xi

    def residuals(self, p):
        if time.perf_counter() - self.t_start > self.budget_s:
            raise _OutOfBudget
        self.n_eval += 1
        xi = self.xi(p)
        delta = p[self.k :].reshape(self.nw, self.n)
        out = np.empty((self.nw, self.L, self.n))
        for w in range(self.nw):
            x = self.x[w, 0] + self.sigma * delta[w]
            out[w, 0] = x
            for i in range(self.L - 1):
                b = self.u[w, i]
                sol = solve_ivp(
                    lambda t, y, b=b: np_features(y, b) @ xi,
                    (0.0, self.dt[w, i]),
                    x,
                    method="RK45",
                    rtol=self.rtol,
                    atol=self.atol,
                )
                x = sol.y[:, -1]
                if not np.all(np.isfinite(x)):
                    out[w, i + 1 :] = 1e3 * self.sigma + self.x[w, i + 1 :]
                    break
                out[w, i + 1] = x
        r = ((out - self.x) / self.sigma).ravel()
        loss = loss_of(r)
        if loss < self.best[0]:
            self.best = (loss, time.perf_counter() - self.t_start, p.copy())
        return r

    def sparsity(self):
        m = self.nw * self.L * self.n
        sp = lil_matrix((m, self.k + self.nw * self.n), dtype=int)
        sp[:, : self.k] = 1
        for w in range(self.nw):
            r0 = w * self.L * self.n
            c0 = self.k + w * self.n
            sp[r0 : r0 + self.L * self.n, c0 : c0 + self.n] = 1
        return sp


def loss_of(r):
    return float(np.sqrt(np.mean(np.asarray(r) ** 2)))


def part1(flight, start, mask):
    sp = ScipyShooting(flight, start, mask, WINDOW)
    p0 = np.zeros(sp.k + sp.nw * sp.n)
    loss0 = loss_of(sp.residuals(p0))
    sp.best = (np.inf, None, None)
    sp.budget_s = SCIPY_BUDGET_S
    sp.t_start = t0 = time.perf_counter()
    try:
        sol = least_squares(
            sp.residuals,
            p0,
            jac="2-point",
            jac_sparsity=sp.sparsity(),
            method="trf",
            x_scale=1.0,
            max_nfev=200,
        )
        t_scipy = time.perf_counter() - t0
        loss_scipy = loss_of(sol.fun)
        xi_scipy = sp.xi(sol.x)
        scipy_status = f"converged: {sol.message}"
        nfev = int(sol.nfev)
    except _OutOfBudget:
        # Stopped at the time budget: report the best loss it had reached and when.
        loss_scipy, t_scipy, p_best = sp.best
        xi_scipy = sp.xi(p_best)
        scipy_status = f"stopped at the {SCIPY_BUDGET_S} s budget; best loss reached so far"
        nfev = None

    t0 = time.perf_counter()
    res = R.refine(flight, start, mask, library=LIB, window=WINDOW)
    jax.block_until_ready(res.xi)
    t_first = time.perf_counter() - t0
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        res = R.refine(flight, start, mask, library=LIB, window=WINDOW)
        jax.block_until_ready(res.xi)
        times.append(time.perf_counter() - t0)
    t_jax = min(times)
    # Time for sindyjax to get below SciPy's final loss: the smallest LM budget that does.
    t_reach, it_reach = None, None
    for it in range(1, int(res.iterations) + 1):
        r_it = R.refine(flight, start, mask, library=LIB, window=WINDOW, max_iter=it)
        if float(r_it.loss) <= loss_scipy * (1 + 1e-9):
            t0 = time.perf_counter()
            r_it = R.refine(flight, start, mask, library=LIB, window=WINDOW, max_iter=it)
            jax.block_until_ready(r_it.xi)
            t_reach, it_reach = time.perf_counter() - t0, it
            break
    xt = np.asarray(true_xi())
    return {
        "problem": {
            "n_samples": N,
            "window": WINDOW,
            "n_windows": sp.nw,
            "unknowns": int(p0.size),
            "residuals": int(sp.nw * sp.L * sp.n),
            "state_noise": 0.01,
            "start": "masked STLSQ on one-step held-input integral rows",
            "loss": "sqrt(mean(((x_sim - x) / std_j)^2))",
        },
        "loss_start": loss0,
        "scipy": {
            "method": "least_squares(trf, 2-point FD, jac_sparsity) + solve_ivp(RK45, "
            "rtol 1e-8, atol 1e-10) per sample interval",
            "time_s": t_scipy,
            "final_loss": loss_scipy,
            "status": scipy_status,
            "tolerances": "least_squares defaults (ftol = xtol = gtol = 1e-8)",
            "nfev": nfev,
            "residual_evaluations_incl_jacobian": int(sp.n_eval),
            "coef_rel_error": coefficient_errors(xi_scipy, xt)["relative_frobenius"],
        },
        "sindyjax": {
            "method": "refine defaults: optimistix LM (Normal+Cholesky), Tsit5 2 steps per "
            "interval (zoh='step'), ForwardMode per-window Jacobians",
            "time_s": t_jax,
            "time_s_first_call_incl_compile": t_first,
            "final_loss": float(res.loss),
            "iterations": int(res.iterations),
            "status": res.status_name,
            "coef_rel_error": coefficient_errors(res.xi, xt)["relative_frobenius"],
            "time_s_to_reach_scipy_final_loss": t_reach,
            "iterations_to_reach_scipy_final_loss": it_reach,
        },
        "speed_ratio_scipy_over_sindyjax": t_scipy / t_jax,
        "speed_ratio_to_same_loss": None if t_reach is None else t_scipy / t_reach,
        "speed_ratio_incl_compile": t_scipy / t_first,
        "note": LOADED,
    }


def _time(f, *args, reps=3):
    jax.block_until_ready(f(*args))
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def part2(flight, start, mask):
    w = _rollout.make_windows(flight, WINDOW)
    rows, cols = np.nonzero(mask)
    s = np.asarray(start)[rows, cols]
    out = {"jacobian_eval_s": {}, "residual_eval_s": {}, "loss_gradient_s": {}}
    configs = {
        "step": _rollout.RolloutConfig(zoh="step"),
        "interval": _rollout.RolloutConfig(zoh="interval"),
        "window_adaptive": _rollout.RolloutConfig(
            zoh="window", adaptive=True, rtol=1e-8, atol=1e-10, max_steps=16 * WINDOW
        ),
    }

    def problem(cfg, mode):
        model = _shooting.SINDyField(
            xi_start=jnp.where(mask, start, 0.0),
            scale=jnp.asarray(np.where(s != 0, np.abs(s), 1.0)),
            rows=jnp.asarray(rows),
            cols=jnp.asarray(cols),
            library=LIB,
        )
        return _shooting.make_problem(flight, model, WINDOW, rollout_cfg=cfg, jacobian=mode)

    th = jnp.zeros(rows.size)
    de = jnp.zeros(w.x.shape[::2])
    for name, cfg in configs.items():
        prob = problem(cfg, "forward")
        jac = jax.jit(lambda a, b, prob=prob: prob.window_jacobians(a, b))
        res = jax.jit(lambda a, b, prob=prob: prob.residuals_and_ok(a, b))
        out["jacobian_eval_s"][f"{name}/forward"] = _time(jac, th, de)
        out["residual_eval_s"][name] = _time(res, th, de)
        print(name, out, flush=True)
    # Reverse mode: RecursiveCheckpointAdjoint + jacrev needs one backward solve per residual
    # row of a window (L n = 2400 here), so it is timed once, on the default ZOH only.
    prob = problem(configs["step"], "reverse")
    jac = jax.jit(lambda a, b, prob=prob: prob.window_jacobians(a, b))
    out["jacobian_eval_s"]["step/reverse"] = _time(jac, th, de, reps=1)
    print("reverse", out, flush=True)
    # Gradient of the scalar loss (what Adam needs): forward-mode block Jacobians transposed
    # (the custom JVP, as refine uses it) vs plain reverse mode through diffrax.
    pf = problem(configs["step"], "forward")
    pr = problem(configs["step"], "reverse")
    g_fwd = jax.jit(jax.grad(lambda p: 0.5 * jnp.sum(_shooting.residual_vector(p, pf) ** 2)))
    g_rev = jax.jit(jax.grad(lambda p: 0.5 * jnp.sum(pr.residuals_and_ok(*p)[0] ** 2)))
    out["loss_gradient_s"]["forward_blocks_transposed"] = _time(g_fwd, (th, de))
    out["loss_gradient_s"]["reverse_RecursiveCheckpointAdjoint"] = _time(g_rev, (th, de))
    gf, gr = g_fwd((th, de)), g_rev((th, de))
    out["loss_gradient_rel_diff"] = float(jnp.linalg.norm(gf[0] - gr[0]) / jnp.linalg.norm(gr[0]))
    print("grad", out, flush=True)
    out["refine_s"] = {}
    for ls in ("normal", "qr"):
        R.refine(flight, start, mask, library=LIB, window=WINDOW, linear_solver=ls)
        t0 = time.perf_counter()
        r = R.refine(flight, start, mask, library=LIB, window=WINDOW, linear_solver=ls)
        jax.block_until_ready(r.xi)
        out["refine_s"][ls] = {
            "time_s": time.perf_counter() - t0,
            "loss": float(r.loss),
            "iterations": int(r.iterations),
        }
    j = out["jacobian_eval_s"]
    out["forward_over_reverse_speedup_jacobian"] = j["step/reverse"] / j["step/forward"]
    out["note"] = LOADED
    out["problem"] = {"n_samples": N, "window": WINDOW, "n_windows": int(w.x.shape[0])}
    return out


def plot(r1, r2, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    names = ["SciPy\nleast_squares+solve_ivp", "sindyjax.refine", "sindyjax.refine\n(+compile)"]
    vals = [
        r1["scipy"]["time_s"],
        r1["sindyjax"]["time_s"],
        r1["sindyjax"]["time_s_first_call_incl_compile"],
    ]
    ax[0].bar(names, vals, color=["tab:gray", "tab:blue", "tab:cyan"])
    ax[0].set_yscale("log")
    ax[0].set_ylabel("wall time to final loss (s)")
    ax[0].set_title(
        f"refine vs SciPy: {r1['speed_ratio_scipy_over_sindyjax']:.0f}x\n"
        f"final loss SciPy {r1['scipy']['final_loss']:.6g}, "
        f"sindyjax {r1['sindyjax']['final_loss']:.6g}",
        fontsize=9,
    )
    j = r2["jacobian_eval_s"]
    keys = list(j)
    ax[1].barh(
        keys,
        [j[k] for k in keys],
        color=["tab:blue" if "forward" in k else "tab:red" for k in keys],
    )
    ax[1].set_xscale("log")
    ax[1].set_xlabel("per-window Jacobians, one evaluation (s)")
    ax[1].set_title("forward (blue) vs reverse (red) mode, ZOH variants", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main():
    flight, start = make_problem()
    mask = paper_mask()
    import json

    # Part 1 first, so that sindyjax's first call really includes the compilation.
    r1 = part1(flight, start, mask)
    write_result("refine", r1)
    print("vs SciPy:", r1, flush=True)
    if "--part1" in sys.argv:  # keep the stored part-2 result (it takes ~10 minutes)
        r2 = json.loads((RESULTS / "refine_adjoint.json").read_text())
    else:
        r2 = part2(flight, start, mask)
        write_result("refine_adjoint", r2)
        print("adjoint/ZOH:", r2)
    plot(r1, r2, RESULTS / "refine.png")


if __name__ == "__main__":
    main()
