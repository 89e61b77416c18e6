"""The precision policy, in fresh processes (the global JAX setting is process state).

``import sindyjax`` changes no global setting; ``sj.fit`` identifies in float64 whatever the
process uses and hands back coefficients in the caller's precision; ``sj.precision`` runs a
block in either precision. The reference is the same fit in a process with x64 enabled.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import sindyjax as sj

_SCRIPT = textwrap.dedent(
    """
    import json, os, sys
    env_at_start = dict(os.environ)
    import numpy as np
    from scipy.integrate import solve_ivp
    if sys.argv[1] == "x64":
        import jax
        jax.config.update("jax_enable_x64", True)
    import jax
    import jax.numpy as jnp
    import sindyjax as sj
    for name in sj._SUBMODULES:  # every layer, not only the lazy top level
        getattr(sj, name)

    out = {"x64_after_import": bool(jax.config.jax_enable_x64),
           "default_dtype": str(jnp.zeros(1).dtype)}

    def f(t, z):
        x, y, w = z
        return [10 * (y - x), x * (28 - w) - y, x * y - 8 / 3 * w]

    t = np.arange(0, 2, 0.002)
    x = solve_ivp(f, (0, t[-1]), [-8, 8, 27], t_eval=t, rtol=1e-12, atol=1e-12).y.T
    # Degree 4: an ill-conditioned library (monomials up to 40^4), where precision matters.
    model = sj.fit(x, sj.polynomial_library(4, 3), sj.STLSQ(0.1), t=t)
    out["xi"] = np.asarray(model.xi, dtype=float).tolist()
    out["xi_dtype"] = str(model.xi.dtype)
    out["r2"] = list(model.info.r2)
    out["dtype_after_fit"] = str(jnp.ones(1).dtype)
    with sj.precision("float64"):
        out["inside_dtype"] = str(jnp.ones(1).dtype)
        theta = sj.polynomial_library(2, 3)(jnp.asarray(x, jnp.float64))
        xi = sj.stlsq(theta, theta @ jnp.arange(30.0).reshape(10, 3) / 7, 0.0)
        out["stlsq_dtype"] = str(xi.dtype)
        out["stlsq_err"] = float(jnp.max(jnp.abs(xi - jnp.arange(30.0).reshape(10, 3) / 7)))
    with sj.precision("float32"):
        out["inside32_dtype"] = str(jnp.ones(1).dtype)
    out["dtype_at_end"] = str(jnp.ones(1).dtype)
    out["x64_at_end"] = bool(jax.config.jax_enable_x64)
    env = dict(os.environ)
    out["env_changed"] = sorted(k for k in set(env) | set(env_at_start)
                                if env.get(k) != env_at_start.get(k))
    print("RESULT" + json.dumps(out))
    """
)


def _run(mode):
    env = dict(os.environ, JAX_ENABLE_X64="0", JAX_PLATFORMS="cpu")
    env.pop("OPENBLAS_NUM_THREADS", None)  # so that a library setting it would be seen
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, mode],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT") :])


@pytest.fixture(scope="module")
def runs():
    return _run("x32"), _run("x64")


@pytest.mark.slow
def test_import_changes_no_global_setting(runs):
    x32, x64 = runs
    assert x32["x64_after_import"] is False and x32["default_dtype"] == "float32"
    assert x64["x64_after_import"] is True and x64["default_dtype"] == "float64"


@pytest.mark.slow
def test_import_fit_and_stlsq_leave_the_environment_unchanged(runs):
    # Neither importing sindyjax nor sj.fit / sj.stlsq / sj.precision sets an environment
    # variable (OPENBLAS_NUM_THREADS used to be set on import); the command line sets it.
    for run in runs:
        assert run["env_changed"] == []
    x32, x64 = runs
    assert x32["x64_at_end"] is False and x64["x64_at_end"] is True


_CLI_ENV = (
    "import os, sys; import sindyjax.cli._main; "
    "print(os.environ.get('OPENBLAS_NUM_THREADS'), 'numpy' in sys.modules, 'jax' in sys.modules)"
)


@pytest.mark.parametrize("user", [None, "2"])
def test_the_command_line_sets_one_blas_thread_before_numpy_loads(user):
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user is not None:
        env["OPENBLAS_NUM_THREADS"] = user
    out = subprocess.run(
        [sys.executable, "-c", _CLI_ENV], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    # Set at the entry point, with neither numpy nor JAX loaded yet; a user's setting is kept.
    assert out.stdout.split() == [user or "1", "False", "False"]


@pytest.mark.slow
def test_fit_identifies_in_float64_in_a_float32_program(runs):
    x32, x64 = runs
    a, b = np.asarray(x32["xi"]), np.asarray(x64["xi"])
    # The same support and the float64 coefficients (rounded once to the caller's float32).
    np.testing.assert_array_equal(a != 0, b != 0)
    assert np.count_nonzero(b) == 7  # Lorenz's seven terms, from the degree-4 library
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(x32["r2"], x64["r2"], rtol=0, atol=1e-12)
    assert x32["xi_dtype"] == "float32" and x64["xi_dtype"] == "float64"
    assert x32["dtype_after_fit"] == "float32"  # nothing leaked into the float32 program


@pytest.mark.slow
def test_precision_context_runs_a_block_in_either_precision(runs):
    x32, x64 = runs
    for run in runs:
        assert run["inside_dtype"] == "float64" and run["stlsq_dtype"] == "float64"
        assert run["stlsq_err"] < 1e-9  # an exact float64 solve
        assert run["inside32_dtype"] == "float32"
    assert x32["dtype_at_end"] == "float32" and x64["dtype_at_end"] == "float64"


def test_unknown_precision_is_a_value_error():
    with pytest.raises(ValueError, match="float64' or 'float32"):
        with sj.precision("float16"):
            pass
