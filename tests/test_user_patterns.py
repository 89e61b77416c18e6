"""Every JAX pattern a user writes around the functional core finishes and equals single fits.

Each case runs in a fresh process under a time limit (``tests/_patterns_worker.py``), so a
deadlock fails here instead of hanging the suite: vmap over library matrices (batch 1 to 64,
the 20 x 2001 x 16 batch that deadlocked jaxlib 0.10's batched LAPACK), its gradient, nested
vmaps, ``lax.map``, vmaps over thresholds / masks / right-hand sides, ``sj.fit`` in a loop,
``sweep_theta`` with noise and ``ensemble``; float32 and float64; one CPU thread and every
core. Every result equals a loop of single ``sj.stlsq`` fits (``tests/_fits.py``).
"""

import os
import subprocess
import sys
import textwrap

import pytest

WORKER = os.path.join(os.path.dirname(__file__), "_patterns_worker.py")
TIMEOUT = 300  # the slowest case takes about 40 s on a 2-core machine


def _run(args, timeout=TIMEOUT):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    try:
        out = subprocess.run(
            [sys.executable, *args], env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired as exc:  # a deadlock: say which pattern it was in
        done = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else exc.stdout
        pytest.fail(f"no result within {timeout} s (a deadlock?); finished before it:\n{done}")
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out.stdout


CASES = [
    pytest.param("float64", 0, "theta", id="float64-all-cores-theta", marks=pytest.mark.slow),
    pytest.param("float64", 1, "other", id="float64-one-core-other", marks=pytest.mark.slow),
    pytest.param("float32", 0, "other", id="float32-all-cores-other", marks=pytest.mark.slow),
    pytest.param("float32", 1, "theta", id="float32-one-core-theta", marks=pytest.mark.slow),
    pytest.param("float64", 1, "theta", id="float64-one-core-theta", marks=pytest.mark.slow),
    pytest.param("float64", 0, "other", id="float64-all-cores-other", marks=pytest.mark.slow),
    pytest.param("float32", 0, "theta", id="float32-all-cores-theta", marks=pytest.mark.slow),
    pytest.param("float32", 1, "other", id="float32-one-core-other", marks=pytest.mark.slow),
]


@pytest.mark.parametrize(("dtype", "cores", "group"), CASES)
def test_user_pattern_finishes_and_equals_single_fits(dtype, cores, group):
    if cores and len(os.sched_getaffinity(0)) < 1:
        pytest.skip("no CPU to pin to")
    out = _run([WORKER, dtype, str(cores), group])
    lines = out.split()
    assert lines[-1] == "DONE", out
    expected = 8 if group == "theta" else 15
    assert out.count("ok ") == expected, out


#: jaxlib 0.10.0-0.10.2 split a batched LAPACK call into thread-pool tasks and wait for them
#: without running one, so two such calls in one program wait on each other on a 2-thread pool
#: (8 of 9 runs of this script hung on an idle 2-core machine; 0.9.2 finished every one).
#: sindyjax's dependency range excludes those releases; this guards the installed one.
CONCURRENT_BATCHED_QR = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(0)
    a, b, c = (jnp.asarray(rng.normal(size=(20, 2001, 16))) for _ in range(3))
    f = jax.jit(lambda a, b, c: [jnp.linalg.qr(x)[0] for x in (a, b, c)])
    for _ in range(3):
        jax.block_until_ready(f(a, b, c))
    print("DONE")
    """
)


def test_installed_jaxlib_runs_concurrent_batched_lapack_calls():
    import jaxlib

    out = _run(["-c", CONCURRENT_BATCHED_QR], timeout=120)
    assert out.split()[-1] == "DONE", f"jaxlib {jaxlib.__version__}: {out}"
