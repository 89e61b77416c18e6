"""One process of the 2-process sweep of tests/test_distributed.py (also a template for hosts).

Usage: python tests/_distributed_worker.py COORDINATOR_ADDRESS N_PROCESSES PROCESS_ID OUT.npy
(every process runs the same script with its own PROCESS_ID; process 0 writes the result).
"""

import sys

import numpy as np


def problem(n_flights=6, m=200, q=8, n=3):
    """Flights of a sparse linear-in-candidates system with 1% noise (seeded, host-side)."""
    rng = np.random.default_rng(0)
    xi = np.zeros((q, n))
    xi[[0, 2, 4], 0] = [1.5, -2.0, 0.7]
    xi[[1, 5], 1] = [3.0, -0.9]
    xi[[3, 6, 7], 2] = [1.0, 2.5, -1.2]
    theta = rng.normal(size=(n_flights, m, q)) * np.array([1, 2, 0.5, 1, 3, 1, 0.2, 1])
    dx = theta @ xi + 0.01 * rng.normal(size=(n_flights, m, n))
    masks = {"classical": None, "masked": (np.abs(xi) > 0) | (rng.random((q, n)) < 0.2)}
    return theta, dx, masks


def main(address, n_proc, pid, out):
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(address, num_processes=n_proc, process_id=pid)
    import sindyjax as sj

    theta, dx, masks = problem()
    assert jax.process_count() == n_proc and len(jax.devices()) > len(jax.local_devices())
    # 6 flights x 5 thresholds x 2 masks = 60 fits over all devices of both processes, in
    # chunks of 16 (4 per device) so several chunks run.
    xi = sj.sweep_flights(theta, dx, [0.0, 0.05, 0.3, 1.0, 2.0], masks=masks, chunk_size=16)
    if pid == 0:
        np.save(out, np.asarray(xi))
    print("OK", pid, len(jax.devices()), flush=True)
    jax.distributed.shutdown()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
