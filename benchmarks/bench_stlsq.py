"""STLSQ sweeps: sindyjax vs PySINDy 2.x on the paper's problem, first-call time, scaling.

(a) The paper's problem (2001 x 16 x 12): 10 derivative-noise levels x 50 thresholds = 500
    masked fits (Listing A3) in float64, side by side in one run: PySINDy's
    ``STLSQ(threshold, alpha=0, max_iter=10)`` looped over the 500 fits (with the paper's
    template: the first support is the thresholded, masked least-squares guess, as in Listing
    A3), a NumPy ``lstsq`` port of the listing looped likewise, and sindyjax through the sweep
    API and through a user's own ``jax.jit(jax.vmap(jax.vmap(sindyjax.stlsq)))``. Agreement
    is checked fit by fit; flops are counted and compared with the machine's peak.
(b) First call, compilation included, in fresh processes (``--first-call-only``: just this,
    to ``first_call[_coresN].json``), pinned under ``--cores`` and with every core; with
    ``--baseline REV`` the package at git revision REV is timed alternately beside it.
(c) Scaling: samples 2e3..2e6 and candidates 15..210 (degree-4 polynomial library of an
    N-variable Lorenz-96 system, N = 2..6), exact derivatives.

Run: ``python benchmarks/bench_stlsq.py`` (``--quick`` for a smoke run). Writes
``benchmarks/results/stlsq.json`` and ``benchmarks/results/stlsq.png``. ``--cores 1`` runs
the whole benchmark, PySINDy and sindyjax alike, pinned to one core (``os.sched_setaffinity``
before anything starts a thread; XLA:CPU then runs one worker thread) and writes
``stlsq_cores1.json``/``.png``: on a shared 2-core machine the two XLA:CPU threads of the
default hand hundreds of small kernels per sweep to each other, and with a third process on
the cores every hand-off waits for the scheduler (measured at load 2.6: the classical 500-fit
sweep 29-210 ms with two threads, 13.4 ms pinned to one core).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

# The cores this process may use before --cores pins it: the first-call runs (b) are timed
# both pinned and with these, a user's process having every core.
ALL_CORES = sorted(os.sched_getaffinity(0))


def _pin_cores(argv):
    """``--cores N``: pin the process before NumPy's OpenBLAS or jax start a thread (their
    pools size themselves from the affinity mask, and every later thread inherits it)."""
    if "--cores" in argv and int(argv[argv.index("--cores") + 1]) > 0:
        allowed = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, allowed[: int(argv[argv.index("--cores") + 1])])


if __name__ == "__main__":
    _pin_cores(sys.argv)

import numpy as np  # noqa: E402

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

from _machine import RESULTS, baseline_checkout, write_result  # noqa: E402

_CPU = {}
# The machine's achievable rates, measured once at the start of main() (machine_probe).
PROBE: dict = {}


def _best(f, repeat, tag=None):
    """Best wall time of ``repeat`` calls (and, under ``tag``, the best CPU time of the process:
    summed over its threads, much less sensitive to other processes on a shared machine)."""
    ts, cs = [], []
    out = None
    for _ in range(repeat):
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    if tag:
        _CPU[tag] = min(cs)
    return min(ts), out


def _best_short(f, repeat):
    """``(best, last output, median)`` wall time of a sub-millisecond call: 3 warm-up calls
    (compilation, first-touch of buffers, the thread pool's wake-up), then ``25 * repeat``
    timed calls (seven calls of 1 ms on a shared machine say more about the machine than
    about the call; the median is recorded beside the best)."""
    for _ in range(3):
        out = f()
    ts = []
    for _ in range(25 * repeat):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return min(ts), out, float(np.median(ts))


def paper_data():
    import jax

    import sindyjax as sj
    from sindyjax import quadcopter as qc

    flight = qc.simulate(jax.random.key(0))
    theta = np.asarray(qc.paper_theta(flight.x, flight.beta))
    return sj, qc, flight, theta


def masked_pysindy(mask):
    import pysindy as ps

    class MaskedSTLSQ(ps.STLSQ):
        """PySINDy STLSQ started from Listing A3's first support (masked lstsq guess)."""

        def _reduce(self, x, y):
            guess = np.linalg.lstsq(x, y, rcond=None)[0] * mask
            self.ind_ = (np.abs(guess) >= self.threshold).T
            return super()._reduce(x, y)

    return MaskedSTLSQ


def _pysindy_median(fit_all, repeats):
    """Median wall and CPU time of ``repeats`` runs of ``fit_all`` (PySINDy is noisy here)."""
    ws, cs = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fit_all()
        ws.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return float(np.median(ws)), float(np.median(cs)), ws


def part_a(repeat, n_pysindy, masked=True, ps_repeats=3):
    import jax
    import jax.numpy as jnp
    from _ports import sparsify_dynamics_np

    sj, qc, flight, theta = paper_data()
    mask = qc.paper_mask() if masked else np.ones((16, 12))
    levels = np.linspace(0.0, 0.05, 10)
    lams = np.logspace(-4, 0, 50)
    key = jax.random.key(42)
    keys = jax.random.split(key, 1)
    noisy = [np.asarray(sj.add_noise(keys[0], flight, derivative=float(lv)).dx) for lv in levels]
    kind = "masked (Listing A3, GenesisXi template)" if masked else "classical (mask all ones)"
    out = {"problem": f"paper 2001 x 16 x 12, {kind}, float64", "fits": 500}

    # sindyjax: sweep API.
    t0 = time.perf_counter()
    smask = mask if masked else None
    res = sj.sweep_theta(theta, flight.dx, lams, noise=levels, masks=smask, key=key)
    res.xi.block_until_ready()
    out["sweep_first_call_s"] = time.perf_counter() - t0
    t_sweep, res = _best(
        lambda: sj.sweep_theta(
            theta, flight.dx, lams, noise=levels, masks=smask, key=key
        ).xi.block_until_ready(),
        repeat,
        "sweep",
    )
    xi_sweep = np.asarray(res)[:, :, 0, 0]  # (10, 50, 16, 12)
    out["sweep_s"] = t_sweep

    # sindyjax: a user's own jit(vmap(vmap(stlsq))).
    th = jnp.asarray(theta)
    dxs = jnp.asarray(np.stack(noisy))
    m = jnp.asarray(mask)
    user = jax.jit(
        jax.vmap(jax.vmap(lambda d, lam: sj.stlsq(th, d, lam, mask=m), (None, 0)), (0, None))
    )
    t0 = time.perf_counter()
    user(dxs, jnp.asarray(lams)).block_until_ready()
    out["user_vmap_first_call_s"] = time.perf_counter() - t0
    t_user, xi_user = _best(
        lambda: user(dxs, jnp.asarray(lams)).block_until_ready(), repeat, "user_vmap"
    )
    xi_user = np.asarray(xi_user)
    out["user_vmap_s"] = t_user

    # PySINDy loop (all 500 fits unless --quick), median of ps_repeats runs.
    ps_cls = masked_pysindy(mask) if masked else None
    order = [(i, j) for i in range(10) for j in range(50)]
    sub = order if n_pysindy >= 500 else order[:: max(1, 500 // n_pysindy)]
    xi_ps = {}
    warnings.filterwarnings("ignore")
    import pysindy as ps

    def fit_all():
        for i, j in sub:
            opt = (ps_cls or ps.STLSQ)(threshold=float(lams[j]), alpha=0.0, max_iter=10)
            opt.fit(theta, noisy[i])
            xi_ps[i, j] = opt.coef_.T

    t_ps, c_ps, all_ps = _pysindy_median(fit_all, ps_repeats)
    t_ps, c_ps = t_ps * 500 / len(sub), c_ps * 500 / len(sub)
    out["pysindy_fits_timed"] = len(sub)
    out["pysindy_repeats_s_for_500"] = [w * 500 / len(sub) for w in all_ps]
    out["pysindy_s_for_500"] = t_ps

    # NumPy lstsq port of the listing, looped.
    t0 = time.perf_counter()
    xi_np = {}
    for i, j in sub:
        xi_np[i, j] = sparsify_dynamics_np(theta, noisy[i], lams[j], 12, mask)
    out["numpy_port_s_for_500"] = (time.perf_counter() - t0) * 500 / len(sub)

    def colrel(a, b):
        scale = np.linalg.norm(b, axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        return float(np.max(np.abs(a - b) / scale))

    def tie(a, b, lam):
        # A coefficient equal to the threshold to rounding (e.g. the exact kinematic
        # coefficients 1 at lambda = 1 without noise) is kept or dropped by the last bit.
        v = np.abs(np.concatenate([a[a != 0], b[b != 0]]))
        return v.size > 0 and np.min(np.abs(v - lam)) <= 1e-9 * lam

    agree = {}
    ties = sorted(
        {(i, j) for (i, j) in xi_np if tie(xi_sweep[i, j], xi_np[i, j], lams[j])}
        | {(i, j) for (i, j) in xi_np if tie(xi_ps[i, j], xi_np[i, j], lams[j])}
    )
    agree["ties"] = [{"noise": float(levels[i]), "threshold": float(lams[j])} for (i, j) in ties]
    for name, ref in (("pysindy", xi_ps), ("numpy_port", xi_np)):
        for label, got in (("sweep", xi_sweep), ("user_vmap", xi_user)):
            keys_ok = [k for k in ref if k not in ties]
            errs = [colrel(got[i, j], ref[i, j]) for (i, j) in keys_ok]
            same = [np.array_equal(got[i, j] != 0, ref[i, j] != 0) for (i, j) in keys_ok]
            same_all = [np.array_equal(got[i, j] != 0, ref[i, j] != 0) for (i, j) in ref]
            agree[f"{label}_vs_{name}"] = {
                "max_rel_error_per_equation_excluding_ties": max(errs),
                "supports_equal_excluding_ties": int(sum(same)),
                "of": len(same),
                "supports_equal_all_fits": int(sum(same_all)),
            }
    ps_vs_np = [colrel(xi_ps[k], xi_np[k]) for k in xi_np if k not in ties]
    agree["pysindy_vs_numpy_port"] = {
        "max_rel_error_per_equation_excluding_ties": max(ps_vs_np),
        "supports_equal_all_fits": int(
            sum(np.array_equal(xi_ps[k] != 0, xi_np[k] != 0) for k in xi_np)
        ),
    }
    out["agreement"] = agree
    out["speedup_sweep_vs_pysindy"] = t_ps / t_sweep
    out["speedup_user_vmap_vs_pysindy"] = t_ps / t_user
    out["cpu_time_s"] = {"pysindy_for_500": c_ps, **_CPU}
    out["cpu_time_speedup_sweep_vs_pysindy"] = c_ps / _CPU["sweep"]
    out["cpu_time_speedup_user_vmap_vs_pysindy"] = c_ps / _CPU["user_vmap"]

    # The limit. Flops of the work actually done: every fit of a block runs the same number of
    # solves (the block's while loop), each a k x k Cholesky (k^3/3) + 2 triangular solves +
    # the masked Gram (3 k^2) per equation, k = q (classical) or the compressed support size
    # (masked: the template allows at most 2 of 16 candidates per equation), plus the fixed
    # work: one QR of Theta (2 m q^2), the 10 noise draws and their Q^T E (2 m q n each).
    trips = _loop_trips(theta, noisy, lams, mask, sparsify_dynamics_np)
    q, n, m_ = 16, 12, theta.shape[0]
    k = int(np.asarray(mask != 0).sum(0).max())
    per_solve = k**3 / 3 + 3 * k**2
    fit_flops = 500 * n * trips * per_solve
    fixed_flops = 2 * m_ * q**2 + 10 * 2 * m_ * q * n
    # Bytes: Theta and the 10 noisy right-hand sides read once; per fit and solve the k x k
    # Gram and factor of each equation (8 bytes each, written and read).
    fixed_bytes = 8 * m_ * (q + 10 * n)
    fit_bytes = 500 * n * trips * 8 * 2 * (k * k + 4 * k)
    t_fixed, _ = _best(
        lambda: sj.sweep_theta(
            theta, flight.dx, lams[:1], noise=levels[:2], masks=smask, key=key
        ).xi.block_until_ready(),
        repeat,
    )
    t_first, _ = _best(
        lambda: sj.sweep_theta(
            theta,
            flight.dx,
            lams,
            noise=levels,
            masks=smask,
            key=key,
            solver=sj.STLSQ(max_iter=0),
        ).xi.block_until_ready(),
        repeat,
    )
    out["limit"] = {
        "flops_per_fit": fit_flops / 500,
        "bytes_per_fit": fit_bytes / 500,
        "ideal_s_at_probed_rates": _ideal(fit_flops + fixed_flops, fit_bytes + fixed_bytes, PROBE),
        "measured_s": t_sweep,
        "measured_over_ideal": t_sweep
        / _ideal(fit_flops + fixed_flops, fit_bytes + fixed_bytes, PROBE),
        "solves_per_fit_worst": trips,
        "solve_size_k": k,
        "flops_fits": fit_flops,
        "flops_fixed": fixed_flops,
        "bytes_fits": fit_bytes,
        "bytes_fixed": fixed_bytes,
        "gflops_per_s_sweep": (fit_flops + fixed_flops) / t_sweep / 1e9,
        "sweep_s_fixed_cost_2_fits": t_fixed,
        "sweep_s_no_refit_rounds_500_fits": t_first,
        "sweep_s_refit_rounds": max(t_sweep - t_first, 0.0),
        "ideal_s_at_10_gflops_and_10_gbytes_per_s": max(
            (fit_flops + fixed_flops) / 1e10, (fit_bytes + fixed_bytes) / 1e10
        ),
    }
    return out, xi_sweep


def machine_probe():
    """The host's achievable float64 rates, measured with jax (and NumPy) in this process.

    ``matmul_gflops``: a jitted 1024 x 1024 x 1024 matmul (XLA's dot, both cores);
    ``numpy_matmul_gflops`` the same with NumPy's OpenBLAS; ``copy_gb_s_dram``: read + write of
    a 256 MB array (``x + 1``); ``stream_gb_s_cache``: a 256 KB array updated 1000 times in a
    jitted ``fori_loop`` (in-cache elementwise traffic, XLA's per-kernel overhead included).
    """
    import jax
    import jax.numpy as jnp

    a = jnp.ones((1024, 1024))
    mm = jax.jit(lambda a: a @ a)
    mm(a).block_until_ready()
    t_mm, _ = _best(lambda: mm(a).block_until_ready(), 5)
    an = np.ones((1024, 1024))
    t_np, _ = _best(lambda: an @ an, 5)
    big = jnp.ones(2**25)
    cp = jax.jit(lambda x: x + 1.0)
    cp(big).block_until_ready()
    t_cp, _ = _best(lambda: cp(big).block_until_ready(), 5)
    small = jnp.ones(2**15)
    loop = jax.jit(lambda x: jax.lax.fori_loop(0, 1000, lambda i, y: y * 0.999 + 1e-3, x))
    loop(small).block_until_ready()
    t_lp, _ = _best(lambda: loop(small).block_until_ready(), 5)
    return {
        "matmul_gflops": 2 * 1024**3 / t_mm / 1e9,
        "numpy_matmul_gflops": 2 * 1024**3 / t_np / 1e9,
        "copy_gb_s_dram": 2 * big.nbytes / t_cp / 1e9,
        "stream_gb_s_cache": 2 * small.nbytes * 1000 / t_lp / 1e9,
    }


def _ideal(flops, nbytes, probe):
    """Time at the probed rates: the larger of flops / matmul rate and bytes / cache rate."""
    return max(flops / (probe["matmul_gflops"] * 1e9), nbytes / (probe["stream_gb_s_cache"] * 1e9))


def _path_rounds(theta, dx, lams):
    """Mean and largest number of solves per equation of a threshold path (first guess + rounds
    until the support is fixed), from a NumPy run of the listing."""
    s = np.linalg.norm(theta, axis=0)
    ts = theta / s
    z0 = np.linalg.lstsq(ts, dx, rcond=None)[0]
    counts = []
    for lam in lams:
        for e in range(dx.shape[1]):
            z, sup, r = z0[:, e], np.ones(theta.shape[1], bool), 0
            while r < 10:
                new = np.abs(z) >= lam * s
                if np.array_equal(new, sup):
                    break
                sup, r = new, r + 1
                z = np.zeros(theta.shape[1])
                if sup.any():
                    z[sup] = np.linalg.lstsq(ts[:, sup], dx[:, e], rcond=None)[0]
            counts.append(1 + r)
    return float(np.mean(counts)), int(np.max(counts))


def _loop_trips(theta, noisy, lams, mask, port):
    """Solves per fit: 1 (first guess) + the rounds until the slowest fit's support is fixed."""
    worst = 0
    for d in noisy:
        for lam in lams:
            xi = np.linalg.lstsq(theta, d, rcond=None)[0] * mask
            last = np.ones_like(mask, bool)
            rounds = 0
            for _ in range(10):
                act = (np.abs(xi) >= lam) & (mask != 0)
                rounds += 1
                if np.array_equal(act, last):
                    break
                for k in range(12):
                    xi[:, k] = 0
                    if act[:, k].any():
                        xi[act[:, k], k] = np.linalg.lstsq(
                            theta[:, act[:, k]], d[:, k], rcond=None
                        )[0]
                last = act
            worst = max(worst, rounds)
    return 1 + worst


FIRST_CALL = r"""
import time, json, sys
t0 = time.perf_counter()
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import sindyjax as sj
from sindyjax import quadcopter as qc
rng = np.random.default_rng(0)
d = np.load(sys.argv[1])
theta, dx = d["theta"], d["dx"]
t_import = time.perf_counter() - t0
mode = sys.argv[2]
t0 = time.perf_counter()
if mode == "stlsq":
    sj.stlsq(theta, dx, 1e-3, mask=qc.paper_mask()).block_until_ready()
elif mode == "sweep":
    sj.sweep_theta(theta, dx, np.logspace(-4, 0, 50), noise=np.linspace(0, 0.05, 10),
                   masks=qc.paper_mask(), key=jax.random.key(0)).xi.block_until_ready()
else:  # a user's jit(vmap(vmap(stlsq))): 10 noisy right-hand sides x 50 thresholds
    import jax.numpy as jnp
    m = jnp.asarray(qc.paper_mask()) if mode == "user_vmap" else None
    th = jnp.asarray(theta)
    dxs = jnp.asarray(dx) * (1.0 + 0.01 * jnp.arange(10.0))[:, None, None]
    f = jax.jit(jax.vmap(jax.vmap(lambda d, lam: sj.stlsq(th, d, lam, mask=m), (None, 0)),
                         (0, None)))
    f(dxs, jnp.logspace(-4, 0, 50)).block_until_ready()
print(json.dumps({"import_s": t_import, "first_call_s": time.perf_counter() - t0}))
"""


def _first_call(tmp, mode, cores, env):
    r = subprocess.run(
        [sys.executable, "-c", FIRST_CALL, str(tmp), mode],
        capture_output=True,
        text=True,
        check=True,
        env=env,
        cwd=tmp.parent,  # not the repository: its sindyjax would shadow a baseline's
        preexec_fn=lambda c=cores: os.sched_setaffinity(0, c),
    )
    return json.loads(r.stdout.strip().splitlines()[-1])


def _medians(runs):
    return {
        "first_call_s": float(np.median([r["first_call_s"] for r in runs])),
        "import_s": float(np.median([r["import_s"] for r in runs])),
        "runs": runs,
    }


def part_b(flight_theta, flight_dx, tmp, repeats=3, baseline=None):
    """First calls (compilation included), each in a fresh process, ``repeats`` times.

    Timed with this process's cores (pinned under ``--cores``) and, when that is fewer, with
    every core the machine lends (a user's process: XLA:CPU compiles with a thread pool sized
    from the affinity mask). Each entry gives the median and every run. ``baseline``: the
    root of another checkout of the package (a worktree at a git revision), run alternately
    with this one, so both are timed on the machine in the same state; its medians go under
    ``"baseline"`` with the ratio.
    """
    np.savez(tmp, theta=flight_theta, dx=flight_dx)
    here = sorted(os.sched_getaffinity(0))
    settings = [("this_process_cores", here)]
    if len(here) < len(ALL_CORES):
        settings.append(("all_cores", ALL_CORES))
    out = {}
    # Python's bytecode cache as a user has it (a sandbox may set this; every fresh process
    # would then compile sindyjax's and JAX's modules again, 0.3-0.4 s of each first call).
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    old_env = None
    if baseline is not None:
        old_env = dict(env, PYTHONPATH=str(baseline) + os.pathsep + env.get("PYTHONPATH", ""))
    try:
        for label, cores in settings:
            block = {"cores": cores}
            for mode in ("stlsq", "user_vmap", "user_vmap_classical", "sweep"):
                runs, old = [], []
                for _ in range(repeats):
                    runs.append(_first_call(tmp, mode, cores, env))
                    if old_env is not None:
                        old.append(_first_call(tmp, mode, cores, old_env))
                block[mode] = _medians(runs)
                if old:
                    block[mode]["baseline"] = _medians(old)
                    block[mode]["speedup_vs_baseline"] = (
                        block[mode]["baseline"]["first_call_s"] / block[mode]["first_call_s"]
                    )
            out[label] = block
    finally:
        tmp.unlink()
    return out


def _l96(x):
    return (np.roll(x, -1, 1) - np.roll(x, 2, 1)) * np.roll(x, 1, 1) - x + 8.0


def part_c(sample_sizes, n_vars):
    import jax
    import jax.numpy as jnp

    import sindyjax as sj
    from sindyjax.identification import polynomial_library

    lams = np.logspace(-2, 0, 20)
    out = {"samples": [], "candidates": []}
    # Samples: Lorenz (N = 3), degree-3 library (q = 20), 20 thresholds in one sweep.
    lib = polynomial_library(3, 3)
    feats = jax.jit(jax.vmap(lib.fn, (0, None)))
    for m in sample_sizes:
        rng = np.random.default_rng(m)
        x = rng.normal(size=(m, 3)) * np.array([8.0, 9.0, 8.0]) + np.array([0.0, 0.0, 25.0])
        dx = np.stack(
            [
                10 * (x[:, 1] - x[:, 0]),
                x[:, 0] * (28 - x[:, 2]) - x[:, 1],
                x[:, 0] * x[:, 1] - 8 / 3 * x[:, 2],
            ],
            axis=1,
        )
        theta = feats(jnp.asarray(x), jnp.zeros((0,)))
        sj.sweep_theta(theta, dx, lams).xi.block_until_ready()  # compile for this m
        t, _ = _best(lambda th=theta, d=dx: sj.sweep_theta(th, d, lams).xi.block_until_ready(), 2)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        out["samples"].append({"m": m, "q": 20, "thresholds": 20, "s": t, "peak_rss_gb": rss})
        print("samples", out["samples"][-1], flush=True)
        del theta
    # Candidates: Lorenz-96 with N variables, degree-4 library, 20 000 samples.
    for nv in n_vars:
        lib = polynomial_library(4, nv)
        rng = np.random.default_rng(nv)
        x = rng.normal(size=(20000, nv)) * 2.0 + 1.0
        theta = jax.jit(jax.vmap(lib.fn, (0, None)))(jnp.asarray(x), jnp.zeros((0,)))
        dx = _l96(x)
        sj.sweep_theta(theta, dx, lams).xi.block_until_ready()
        t, xi = _best(lambda th=theta, d=dx: sj.sweep_theta(th, d, lams).xi.block_until_ready(), 2)
        exact = int(np.sum(np.asarray(xi)[0, 0, 0, 0] != 0))
        out["candidates"].append(
            {
                "n_vars": nv,
                "q": lib.n_features,
                "m": 20000,
                "thresholds": 20,
                "s": t,
                "terms_at_smallest_lambda": exact,
            }
        )
        print("candidates", out["candidates"][-1], flush=True)
    return out


SYSTEMS = {  # 3-state polynomial systems (degree <= 3), right-hand sides and sampling scale
    "lorenz": (lambda x, y, z: (10 * (y - x), x * (28 - z) - y, x * y - 8 / 3 * z), 8, 25),
    "rossler": (lambda x, y, z: (-y - z, x + 0.2 * y, 0.2 + z * (x - 5.7)), 5, 0),
    "chen": (lambda x, y, z: (35 * (y - x), -7 * x - x * z + 28 * y, x * y - 3 * z), 8, 20),
    "lu": (lambda x, y, z: (36 * (y - x), -x * z + 20 * y, x * y - 3 * z), 8, 20),
    "sprott_b": (lambda x, y, z: (0.4 * y * z, x - y, 1.2 - x * y), 2, 0),
    "halvorsen": (
        lambda x, y, z: (
            -1.3 * x - 4 * y - 4 * z - y * y,
            -1.3 * y - 4 * z - 4 * x - z * z,
            -1.3 * z - 4 * x - 4 * y - x * x,
        ),
        4,
        0,
    ),
    "rabinovich_fabrikant": (
        lambda x, y, z: (
            y * (z - 1 + x * x) + 0.87 * x,
            x * (3 * z + 1 - x * x) + 0.87 * y,
            -2 * z * (1.1 + x * y),
        ),
        1,
        0,
    ),
    "arneodo": (lambda x, y, z: (y, z, 5.5 * x - 3.5 * y - z - x**3), 1, 0),
    "genesio_tesi": (lambda x, y, z: (y, z, -x - 1.1 * y - 0.44 * z + x * x), 1, 0),
    "nose_hoover": (lambda x, y, z: (y, -x + y * z, 1 - y * y), 2, 0),
}


def part_e(repeat, ps_repeats, n_thr=51, m=2000):
    """Threshold paths: 51 thresholds, degree-3 library (q = 20), 2000 samples, 1% noise."""
    import jax
    import jax.numpy as jnp
    import pysindy as ps

    import sindyjax as sj
    from sindyjax.identification import polynomial_library

    warnings.filterwarnings("ignore")
    lib = polynomial_library(3, 3)
    feats = jax.jit(jax.vmap(lib.fn, (0, None)))
    lams = np.logspace(-3, 1, n_thr)
    rows = {}
    for name, (f, scale, offset) in SYSTEMS.items():
        rng = np.random.default_rng(len(name))
        x = rng.normal(size=(m, 3)) * scale + np.array([0.0, 0.0, offset])
        dx = np.stack(f(*x.T), axis=1)
        dx = dx + 0.01 * dx.std(0) * rng.normal(size=dx.shape)
        theta = np.asarray(feats(jnp.asarray(x), jnp.zeros((0,))))
        t_sw, xi_sw, med_sw = _best_short(
            lambda th=theta, d=dx: sj.sweep_theta(th, d, lams).xi.block_until_ready(), repeat
        )
        th = jnp.asarray(theta)
        user = jax.jit(jax.vmap(lambda lam, th=th, d=dx: sj.stlsq(th, d, lam)))
        t_us, xi_us, med_us = _best_short(
            lambda u=user: u(jnp.asarray(lams)).block_until_ready(), repeat
        )
        # The same with Theta an argument of the jit (traced: its route chosen in the program).
        user_arg = jax.jit(jax.vmap(sj.stlsq, (None, None, 0)))
        dxj = jnp.asarray(dx)
        t_ua, xi_ua, med_ua = _best_short(
            lambda u=user_arg, t=th, d=dxj: u(t, d, jnp.asarray(lams)).block_until_ready(), repeat
        )
        refs = {}

        def fit_all(th=theta, d=dx, refs=refs):
            for j, lam in enumerate(lams):
                opt = ps.STLSQ(threshold=float(lam), alpha=0.0, max_iter=10)
                opt.fit(th, d)
                refs[j] = opt.coef_.T

        t_ps, c_ps, _ = _pysindy_median(fit_all, ps_repeats)
        xs, xu = np.asarray(xi_sw)[0, :, 0, 0], np.asarray(xi_us)
        mean_solves, max_solves = _path_rounds(theta, dx, lams)
        q, n = theta.shape[1], dx.shape[1]
        # Fixed: the Gram matrix (or QR) of [Theta, dX]; per fit and solve and equation: the
        # masked q x q Gram (q^2), its Cholesky (q^3 / 3), two triangular solves (2 q^2).
        flops_fixed = 2 * m * q * (q + n)
        flops_fit = n * mean_solves * (q**3 / 3 + 3 * q**2)
        bytes_fixed = 8 * m * (q + n)
        bytes_fit = n * mean_solves * 8 * 2 * (q * q + 4 * q)
        rows[name] = {
            "limit": {
                "solves_per_equation_mean": mean_solves,
                "solves_per_equation_max": max_solves,
                "flops_fixed": flops_fixed,
                "flops_per_fit": flops_fit,
                "bytes_fixed": bytes_fixed,
                "bytes_per_fit": bytes_fit,
                "ideal_s_51_fits": _ideal(
                    flops_fixed + n_thr * flops_fit, bytes_fixed + n_thr * bytes_fit, PROBE
                ),
            },
            "pysindy_s": t_ps,
            "pysindy_cpu_s": c_ps,
            "sweep_s": t_sw,
            "sweep_median_s": med_sw,
            "user_vmap_s": t_us,
            "user_vmap_median_s": med_us,
            "user_vmap_theta_argument_s": t_ua,
            "user_vmap_theta_argument_median_s": med_ua,
            "speedup_user_vmap_theta_argument": t_ps / t_ua,
            "speedup_sweep": t_ps / t_sw,
            "speedup_user_vmap": t_ps / t_us,
            "supports_equal_sweep": int(
                sum(np.array_equal(xs[j] != 0, refs[j] != 0) for j in range(n_thr))
            ),
            "supports_equal_user_vmap": int(
                sum(np.array_equal(xu[j] != 0, refs[j] != 0) for j in range(n_thr))
            ),
            "supports_equal_user_vmap_theta_argument": int(
                sum(np.array_equal(np.asarray(xi_ua)[j] != 0, refs[j] != 0) for j in range(n_thr))
            ),
            "of": n_thr,
        }
        print("path", name, rows[name], flush=True)
    ratios = [r["speedup_sweep"] for r in rows.values()]
    ratios_u = [r["speedup_user_vmap"] for r in rows.values()]
    ratios_a = [r["speedup_user_vmap_theta_argument"] for r in rows.values()]
    return {
        "problem": f"{len(rows)} systems, degree-3 library q=20, m={m}, {n_thr} thresholds",
        "systems": rows,
        "min_speedup_sweep": min(ratios),
        "median_speedup_sweep": float(np.median(ratios)),
        "min_speedup_user_vmap": min(ratios_u),
        "median_speedup_user_vmap": float(np.median(ratios_u)),
        "min_speedup_user_vmap_theta_argument": min(ratios_a),
        "median_speedup_user_vmap_theta_argument": float(np.median(ratios_a)),
    }


def part_d(xi64_sweep):
    """float32: the same 500 masked fits, against the float64 results."""
    import jax
    import jax.numpy as jnp

    sj, qc, flight, theta = paper_data()
    mask = qc.paper_mask()
    levels = np.linspace(0.0, 0.05, 10)
    lams = np.logspace(-4, 0, 50)
    th32 = jnp.asarray(theta, jnp.float32)
    dx32 = jnp.asarray(flight.dx, jnp.float32)
    from sindyjax.identification._routes import _ROUTES, _route_jit

    route = _ROUTES[int(_route_jit(th32, False))]
    f = lambda: sj.sweep_theta(  # noqa: E731
        th32, dx32, lams, noise=levels, masks=mask, key=jax.random.key(42)
    ).xi.block_until_ready()
    f()
    t, xi32 = _best(f, 3)
    xi32 = np.asarray(xi32)[:, :, 0, 0].astype(float)
    same = np.all((xi32 != 0) == (xi64_sweep != 0), axis=(-2, -1))
    scale = np.linalg.norm(xi64_sweep, axis=-2, keepdims=True)
    scale = np.where(scale > 0, scale, 1.0)
    rel = np.abs(xi32 - xi64_sweep) / scale
    xi_true = np.asarray(qc.true_xi())
    clean32 = np.asarray(sj.stlsq(th32, dx32, 1e-3, mask=mask)).astype(float)
    clean32c = np.asarray(sj.stlsq(th32, dx32, 1e-3)).astype(float)
    return {
        "route": route,
        "sweep_s": t,
        "supports_equal_to_float64": int(same.sum()),
        "of": int(same.size),
        "max_rel_error_per_equation_where_supports_equal": float(rel[same].max()),
        "noise_free_masked_rel_error_vs_truth": float(
            np.linalg.norm(clean32 - xi_true) / np.linalg.norm(xi_true)
        ),
        "noise_free_masked_support_exact": bool(np.array_equal(clean32 != 0, xi_true != 0)),
        "noise_free_classical_support_exact": bool(np.array_equal(clean32c != 0, xi_true != 0)),
    }


def plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = result["scaling"]
    panels = [("paper_500_fits", "masked"), ("paper_500_fits_classical", "classical")]
    fig, ax = plt.subplots(1, 4 if c["samples"] else 2, figsize=(20 if c["samples"] else 11, 4.2))
    names = ["PySINDy loop", "NumPy lstsq port", "sindyjax sweep", "sindyjax jit(vmap(vmap))"]
    for k, (key, kind) in enumerate(panels):
        a = result[key]
        vals = [a["pysindy_s_for_500"], a["numpy_port_s_for_500"], a["sweep_s"], a["user_vmap_s"]]
        ax[k].bar(names, vals, color=["gray", "silver", "C0", "C1"])
        ax[k].set_yscale("log")
        ax[k].set_ylabel(f"seconds for 500 {kind} fits")
        ax[k].set_title(
            f"{kind}: {a['speedup_sweep_vs_pysindy']:.0f}x (sweep), "
            f"{a['speedup_user_vmap_vs_pysindy']:.0f}x (vmap) wall clock"
        )
        ax[k].tick_params(axis="x", rotation=20)
    if c["samples"]:
        ms = [r["m"] for r in c["samples"]]
        ax[2].loglog(ms, [r["s"] for r in c["samples"]], "o-", label="sweep of 20 thresholds")
        ax[2].loglog(ms, [c["samples"][0]["s"] * m / ms[0] for m in ms], "k--", label="linear")
        ax[2].set_xlabel("samples m (q = 20)")
        ax[2].set_ylabel("s")
        ax[2].legend()
        ax[2].set_title("samples")
        qs = [r["q"] for r in c["candidates"]]
        ax[3].loglog(qs, [r["s"] for r in c["candidates"]], "o-")
        ax[3].set_xlabel("candidates q (degree-4 library, m = 2e4)")
        ax[3].set_ylabel("s")
        ax[3].set_title("candidates")
    fig.suptitle(result["note"][:120])
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument(
        "--cores", type=int, default=0, help="pin the process to this many cores (0: all)"
    )
    ap.add_argument(
        "--first-call-only",
        action="store_true",
        help="only (b): write first_call.json (or first_call_cores<N>.json)",
    )
    ap.add_argument(
        "--baseline",
        metavar="REV",
        help="with --first-call-only: also time the package at this git revision, alternately",
    )
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    load = os.getloadavg()
    if args.first_call_only:
        _, _, flight, theta = paper_data()
        with baseline_checkout(args.baseline) as old:
            tmp = Path(tempfile.mkdtemp(prefix="first_call_")) / "flight.npz"
            b = part_b(theta, np.asarray(flight.dx), tmp, repeats=5, baseline=old)
        b["note"] = (
            f"load average at start {load[0]:.1f}, at end {os.getloadavg()[0]:.1f}; medians "
            "of 5 fresh processes per entry (import excluded from first_call_s)"
            + (f"; baseline: the package at {args.baseline}, run alternately" if old else "")
        )
        print(json.dumps(b, indent=1))
        print(
            "wrote", write_result("first_call" + (f"_cores{args.cores}" if args.cores else ""), b)
        )
        return
    t0 = time.time()
    PROBE.update(machine_probe())
    print("probe", PROBE, flush=True)
    rep = 3 if args.quick else 7
    n_ps = 50 if args.quick else 500
    ps_rep = 3
    a, xi64 = part_a(repeat=rep, n_pysindy=n_ps, masked=True, ps_repeats=ps_rep)
    print(json.dumps(a, indent=1), flush=True)
    a_cl, _ = part_a(repeat=rep, n_pysindy=n_ps, masked=False, ps_repeats=ps_rep)
    print(json.dumps(a_cl, indent=1), flush=True)
    e = part_e(rep, ps_rep)
    print(json.dumps(e, indent=1), flush=True)
    d = part_d(xi64)
    print(json.dumps(d, indent=1), flush=True)
    sj, qc, flight, theta = paper_data()
    b = part_b(theta, np.asarray(flight.dx), RESULTS / "_first_call_tmp.npz")
    print(json.dumps(b, indent=1), flush=True)
    c = {"samples": [], "candidates": []}
    if not args.skip_scaling:
        sizes = [2000, 20000, 200000] if args.quick else [2000, 20000, 200000, 2000000]
        nv = [2, 3, 4] if args.quick else [2, 3, 4, 5, 6]
        c = part_c(sizes, nv)
    prof = RESULTS / ("stlsq_profile" + (f"_cores{args.cores}" if args.cores else "") + ".json")
    limit = {
        "machine_probe": PROBE,
        "profile": json.loads(prof.read_text()) if prof.exists() else None,
        "how": (
            "ideal = max(flops / matmul rate, bytes / in-cache stream rate) with the work each "
            "program really does (its solves per fit counted with a NumPy run of the listing); "
            "profile: benchmarks/profile_stlsq.py (perf, shares of CPU samples by library)"
        ),
    }
    result = {
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "limit": limit,
        "note": (
            f"shared machine: load average at start {load[0]:.1f}, at end "
            f"{os.getloadavg()[0]:.1f} on 2 cores (a shared machine: other jobs may run); "
            "sindyjax times are best-of-N wall clock, "
            "PySINDy times the median of "
            f"{ps_rep} runs; CPU-time ratios (process time, all threads) are given too"
            + ("; scaling not run (--skip-scaling)" if args.skip_scaling else "")
        ),
        "paper_500_fits": a,
        "paper_500_fits_classical": a_cl,
        "degree3_paths": e,
        "first_call": b,
        "scaling": c,
        "float32": d,
        "wall_s": time.time() - t0,
    }
    name = ("stlsq_quick" if args.quick else "stlsq") + (
        f"_cores{args.cores}" if args.cores else ""
    )
    path = write_result(name, result)
    plot(result, RESULTS / f"{name}.png")
    print("wrote", path)


if __name__ == "__main__":
    main()
