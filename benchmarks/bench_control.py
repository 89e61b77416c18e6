"""Benchmark: sindyjax.lqr against SciPy's solve_continuous_are (what a user would pick).

The paper's problem (eqs 41-42, 12 states, 4 inputs, Q = I, R = 1e6 I) and batches of
perturbed copies of it (every nonzero of A and B scaled by a random factor in [0.9, 1.1], as
a sweep over identified models produces). Side by side in one run:

* SciPy: ``scipy.linalg.solve_continuous_are`` + ``K = R^-1 B^T P``, one call per problem
  (a Python loop for a batch).
* sindyjax: ``jax.jit(sindyjax.lqr)`` for one problem, ``jax.jit(jax.vmap(sindyjax.lqr))`` for
  a batch (one compiled call); compilation timed separately and excluded from the ratio.
* Also: the gradient of ``trace(P)`` with respect to ``(A, B)`` (custom VJP, one adjoint
  Lyapunov solve) against a central finite-difference gradient built from SciPy calls
  (``2 (n^2 + n p)`` solves), the only way to get it from SciPy.

Accuracy is reported as the largest relative gain difference to SciPy. Results go to
``benchmarks/results/control_lqr.json`` and ``control_lqr.png``.

SciPy runs with one BLAS thread (set before NumPy is imported), its fastest setting for
matrices this small.

Run: ``python benchmarks/bench_control.py`` (``SINDYJAX_SMALL=1``: smaller
batches, fewer repeats).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

# 12 x 12 problems: multithreaded BLAS only adds overhead (and on a shared machine a lot of
# it), so SciPy gets its best setting, one BLAS thread, as a careful user would choose.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _machine import RESULTS, write_result  # noqa: E402

import sindyjax as sj  # noqa: E402

SMALL = os.environ.get("SINDYJAX_SMALL") == "1"


def paper_pair():
    A = np.zeros((12, 12))
    for i, j in [(0, 6), (1, 7), (2, 8), (3, 11), (4, 10), (5, 9)]:
        A[i, j] = 1.0
    b1 = -4.725 / 7.302
    A[6, 4], A[7, 5] = 14.32 * b1, -14.29 * b1
    B = np.zeros((12, 4))
    B[8, 0], B[9, 1], B[10, 2], B[11, 3] = 7.302, 8169, 5939, 4087
    return A, B


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        # (best of several: the shared machine adds noise, never speed)
        times.append(time.perf_counter() - t)
    return min(times)


def scipy_lqr(A, B, Q, R):
    P = sla.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def main():
    A, B = paper_pair()
    Q, R = np.eye(12), 1e6 * np.eye(4)
    repeats = 3 if SMALL else 7
    batches = [1, 16] if SMALL else [1, 16, 64, 256]
    rng = np.random.default_rng(0)

    lqr_jit = jax.jit(sj.lqr)
    t = time.perf_counter()
    lqr_jit(A, B, Q, R).block_until_ready()
    compile_single = time.perf_counter() - t
    single_sj = best_of(lambda: lqr_jit(A, B, Q, R).block_until_ready(), repeats)
    single_sp = best_of(lambda: scipy_lqr(A, B, Q, R), repeats)
    K_ref = scipy_lqr(A, B, Q, R)
    err_single = float(np.abs(np.asarray(lqr_jit(A, B, Q, R)) - K_ref).max() / np.abs(K_ref).max())

    batched = jax.jit(jax.vmap(sj.lqr, in_axes=(0, 0, None, None)))
    rows = []
    for b in batches:
        As = A[None] * rng.uniform(0.9, 1.1, (b, 12, 12))
        Bs = B[None] * rng.uniform(0.9, 1.1, (b, 12, 4))
        t = time.perf_counter()
        batched(As, Bs, Q, R).block_until_ready()
        comp = time.perf_counter() - t
        t_sj = best_of(lambda As=As, Bs=Bs: batched(As, Bs, Q, R).block_until_ready(), repeats)
        t_sp = best_of(
            lambda As=As, Bs=Bs, b=b: [scipy_lqr(As[i], Bs[i], Q, R) for i in range(b)], repeats
        )
        Ks = np.asarray(batched(As, Bs, Q, R))
        ref = np.stack([scipy_lqr(As[i], Bs[i], Q, R) for i in range(b)])
        err = float(np.max(np.abs(Ks - ref)) / np.abs(ref).max())
        rows.append(
            {
                "batch": b,
                "sindyjax_s": t_sj,
                "scipy_s": t_sp,
                "speedup_scipy_over_sindyjax": t_sp / t_sj,
                "compile_s": comp,
                "max_rel_gain_difference": err,
            }
        )
        print(
            f"batch {b:4d}: sindyjax {t_sj * 1e3:8.2f} ms, scipy {t_sp * 1e3:8.2f} ms, ratio "
            f"{t_sp / t_sj:6.2f}, max rel dK {err:.1e}"
        )

    # Gradient of trace(P) w.r.t. (A, B): custom VJP vs SciPy central differences.
    def cost(A, B):
        return jnp.trace(sj.solve_continuous_are(A, B, Q, R))

    grad = jax.jit(jax.grad(cost, argnums=(0, 1)))
    t = time.perf_counter()
    jax.block_until_ready(grad(A, B))
    compile_grad = time.perf_counter() - t
    t_grad = best_of(lambda: jax.block_until_ready(grad(A, B)), repeats)

    def fd_grad():
        h = 1e-6
        gA = np.zeros_like(A)
        gB = np.zeros_like(B)
        for M, G in ((A, gA), (B, gB)):
            for idx in np.ndindex(M.shape):
                step = h * max(1.0, abs(M[idx]))
                Mp, Mm = M.copy(), M.copy()
                Mp[idx] += step
                Mm[idx] -= step
                args_p = (Mp, B) if M is A else (A, Mp)
                args_m = (Mm, B) if M is A else (A, Mm)
                cp = np.trace(sla.solve_continuous_are(*args_p, Q, R))
                cm = np.trace(sla.solve_continuous_are(*args_m, Q, R))
                G[idx] = (cp - cm) / (2 * step)
        return gA, gB

    t = time.perf_counter()
    gA_fd, gB_fd = fd_grad()
    t_fd = time.perf_counter() - t
    gA, gB = grad(A, B)
    grad_err = float(
        max(np.abs(gA - gA_fd).max(), np.abs(gB - gB_fd).max())
        / max(np.abs(gA_fd).max(), np.abs(gB_fd).max())
    )
    print(
        f"gradient: sindyjax {t_grad * 1e3:.2f} ms, scipy FD {t_fd * 1e3:.1f} ms, "
        f"ratio {t_fd / t_grad:.1f}, rel diff {grad_err:.1e}"
    )

    payload = {
        "problem": "paper eqs 41-42 (n=12, p=4), Q=I, R=1e6 I; batches of +-10% perturbations",
        "note": "SciPy with one BLAS thread (its fastest setting here); the machine's load "
        "while this ran is under machine.load_average",
        "single": {
            "sindyjax_s": single_sj,
            "scipy_s": single_sp,
            "speedup_scipy_over_sindyjax": single_sp / single_sj,
            "compile_s": compile_single,
            "max_rel_gain_difference": err_single,
        },
        "batch": rows,
        "gradient_trace_P": {
            "sindyjax_vjp_s": t_grad,
            "scipy_central_fd_s": t_fd,
            "speedup_fd_over_vjp": t_fd / t_grad,
            "compile_s": compile_grad,
            "max_rel_difference": grad_err,
        },
        "small": SMALL,
    }
    name = "control_lqr_small" if SMALL else "control_lqr"
    out = write_result(name, payload)
    print("wrote", out)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    bs = [r["batch"] for r in rows]
    ax.loglog(bs, [r["scipy_s"] for r in rows], "s--", label="SciPy solve_continuous_are (loop)")
    ax.loglog(bs, [r["sindyjax_s"] for r in rows], "o-", label="sindyjax.lqr (jit + vmap)")
    ax.set_xlabel("number of LQR problems (12 states, 4 inputs)")
    ax.set_ylabel("wall time (s)")
    ax.set_title("CARE + gain, paper's problem (shared machine)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}.png", dpi=120)


if __name__ == "__main__":
    main()
