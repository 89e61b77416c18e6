"""A sweep sharded over 4 (virtual CPU) devices equals the single-device sweep."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import sindyjax as sj
    assert len(jax.devices()) == 4, jax.devices()
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(200, 8)) * np.array([1, 2, 0.5, 1, 3, 1, 0.2, 1])
    xi = np.zeros((8, 3))
    xi[[0, 2, 4], 0] = [1.5, -2.0, 0.7]
    xi[[1, 5], 1] = [3.0, -0.9]
    xi[[3, 6, 7], 2] = [1.0, 2.5, -1.2]
    dx = theta @ xi
    masks = {"classical": None, "masked": np.abs(xi) > 0}
    kw = dict(noise=[0.0, 0.05], masks=masks, n_seeds=3, key=jax.random.key(0))
    # Not 1.0: the coefficient 1.0 of the noise-free data would be an exact tie (|xi| = lambda
    # to rounding), decided by the last bit of each batching's own rounding.
    lams = [0.01, 0.3, 1.1]
    one = sj.sweep_theta(theta, dx, lams, **kw)
    # 36 fits in chunks of 10 (padded to 12 = 3 per device) over 4 devices.
    sharded = sj.sweep_theta(theta, dx, lams, devices="all", chunk_size=10, **kw)
    a, b = np.asarray(one.xi), np.asarray(sharded.xi)
    assert np.array_equal(a != 0, b != 0)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    mesh = sj.identification.fit_mesh()
    assert mesh.devices.size == 4
    print("OK", float(np.abs(a - b).max()))
    """
)


def _run_on_cpu_devices(script, n_devices, timeout):
    """Run ``script`` in a fresh process with ``n_devices`` virtual CPU devices; it prints OK."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n_devices}"
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=timeout
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().startswith("OK")


@pytest.mark.slow
def test_sharded_sweep_equals_unsharded():
    _run_on_cpu_devices(SCRIPT, 4, timeout=600)


MANY_FLIGHTS = textwrap.dedent(
    """
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import sindyjax as sj
    assert len(jax.devices()) == 2, jax.devices()
    rng = np.random.default_rng(0)
    n_flights, m, q, n = 10000, 200, 10, 3
    xi = np.zeros((q, n)); xi[[0, 3, 5], 0] = [1.5, -2.0, 0.7]; xi[[1, 6], 1] = [3.0, -0.9]
    xi[[2, 7, 9], 2] = [1.0, 2.5, -1.2]
    theta = rng.normal(size=(n_flights, m, q))
    dx = theta @ xi + 0.01 * rng.normal(size=(n_flights, m, n))
    masks = {"classical": None, "masked": np.abs(xi) > 0}
    lams = [0.05, 0.5]
    two = np.asarray(sj.sweep_flights(theta, dx, lams, masks=masks))
    one = np.asarray(sj.sweep_flights(theta, dx, lams, masks=masks, devices=jax.devices()[:1]))
    assert np.array_equal(one != 0, two != 0)
    np.testing.assert_allclose(one, two, rtol=1e-10, atol=1e-13)
    assert np.array_equal(two[:, 0, 1] != 0, np.broadcast_to(xi != 0, two[:, 0, 1].shape))
    print("OK")
    """
)


@pytest.mark.slow
def test_two_cpu_devices_of_one_process_do_not_deadlock():
    """10^4 flights on 2 virtual CPU devices hung (both devices' batched LAPACK dtrsm kernels
    waiting on the one shared thread pool) before the sharded solves were traced pure-XLA;
    the result equals the single-device sweep."""
    _run_on_cpu_devices(MANY_FLIGHTS, 2, timeout=300)
