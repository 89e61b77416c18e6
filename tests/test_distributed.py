"""A sweep over flights x thresholds on 2 local processes (jax.distributed) equals one process."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import sindyjax as sj

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from _distributed_worker import problem  # noqa: E402

THRESHOLDS = [0.0, 0.05, 0.3, 1.0, 2.0]


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_process_sweep_equals_single_process(tmp_path):
    out = tmp_path / "xi.npy"
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"  # 2 processes x 2 devices
    env["JAX_PLATFORMS"] = "cpu"
    address = f"127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, str(HERE / "_distributed_worker.py"), address, "2", str(i), str(out)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    logs = [p.communicate(timeout=600) for p in procs]
    for i, (p, (so, se)) in enumerate(zip(procs, logs, strict=True)):
        assert p.returncode == 0, se[-3000:]
        assert so.strip().splitlines()[-1] == f"OK {i} 4", so  # 4 global devices
    got = np.load(out)

    theta, dx, masks = problem()
    one = np.asarray(sj.sweep_flights(theta, dx, THRESHOLDS, masks=masks, devices=None))
    assert got.shape == one.shape == (6, 5, 2, 8, 3)
    np.testing.assert_array_equal(got, one)  # element for element
    # And each fit is the plain stlsq fit (an independent path: one fit, no batching).
    stack = [None, masks["masked"]]
    for f in (0, 5):
        for j, lam in enumerate(THRESHOLDS):
            for k, mk in enumerate(stack):
                ref = np.asarray(sj.stlsq(theta[f], dx[f], lam, mask=mk))
                assert np.array_equal(got[f, j, k] != 0, ref != 0)
                np.testing.assert_allclose(got[f, j, k], ref, rtol=1e-10, atol=1e-12)
    assert np.count_nonzero(got[:, 1, 1]) == 6 * 8  # the true 8 terms per flight at 0.05
    assert jax.process_count() == 1
