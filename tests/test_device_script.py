"""benchmarks/device.sh, the prepared accelerator run, at its small size on the CPU.

A GPU is not available in CI, so this is what keeps the script working (a refinement step
that passes a bare ``xi`` is the kind of break it catches). The small run must finish, name
its device, and recover the paper's sparse structure in its multi-flight sweep.
"""

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_device_script_runs_small_on_cpu(tmp_path):
    env = dict(os.environ, SINDYJAX_DEVICE_SIZE="small", SINDYJAX_RESULTS_DIR=str(tmp_path))
    env["PYTHONPATH"] = str(ROOT)
    out = subprocess.run(
        ["bash", str(ROOT / "benchmarks" / "device.sh")],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads((tmp_path / "device_small.json").read_text())
    assert result["device_kind"] == "cpu" and result["size"] == "small"
    assert result["sweeps"]["flights"]["support_exact_at_0.01"] is True
    assert result["sweeps"]["masked"]["fits"] == result["sweeps"]["classical"]["fits"] == 500
    assert result["simulator"]["flights_per_s"] > 0 and result["refine"]["s_per_flight"] > 0
