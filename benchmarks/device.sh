#!/usr/bin/env bash
# One prepared accelerator run (< 10 min on a GPU): sweeps (10^6 fits), sweeps over 10^4
# flights, the simulator (10^4 flights) and refinement, with the device name in the result.
#
#   benchmarks/device.sh            # full size (a GPU; needs jax[cuda12])
#   SINDYJAX_DEVICE_SIZE=small benchmarks/device.sh   # quick check on any machine (CPU)
#
# Writes benchmarks/results/device_<size>.json (and prints each number as it comes).
set -euo pipefail
cd "$(dirname "$0")/.."
export SINDYJAX_DEVICE_SIZE="${SINDYJAX_DEVICE_SIZE:-full}"
export PYTHONPATH="${PYTHONPATH:-$PWD}"
PY="${PYTHON:-python}"
"$PY" -c "import jax; print('devices:', jax.devices())"
# A GPU run keeps JAX from preallocating 75% of the memory up front (other users, XLA pools).
export XLA_PYTHON_CLIENT_PREALLOCATE="${XLA_PYTHON_CLIENT_PREALLOCATE:-false}"
timeout "${SINDYJAX_DEVICE_TIMEOUT:-570}" "$PY" benchmarks/bench_device.py
