"""Describe the machine a benchmark ran on (recorded with every result file)."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from datetime import datetime, timezone
from pathlib import Path

# SINDYJAX_RESULTS_DIR: write elsewhere (the test suite runs device.sh into a temporary folder).
RESULTS = Path(os.environ.get("SINDYJAX_RESULTS_DIR") or Path(__file__).parent / "results")


def machine_info() -> dict:
    """CPU model, core count, memory, Python and package versions, JAX devices."""
    import jax
    import numpy as np

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem_gb = None
    try:
        mem_gb = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError):
        pass
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = ""
    versions = {}
    for pkg in (
        "jax",
        "jaxlib",
        "equinox",
        "diffrax",
        "optimistix",
        "optax",
        "numpy",
        "scipy",
        "pysindy",
    ):
        try:
            import importlib.metadata as md

            versions[pkg] = md.version(pkg)
        except Exception:
            pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": mem_gb,
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "numpy_blas": np.__config__.CONFIG.get("Build Dependencies", {}).get("blas", {}).get("name")
        if hasattr(np.__config__, "CONFIG")
        else None,
        "versions": versions,
        "commit": commit,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        # The load on the machine when the result was written (1, 5 and 15 minute averages):
        # timings taken beside other jobs read slower.
        "load_average": [round(x, 2) for x in os.getloadavg()],
    }


def write_result(name: str, payload: dict) -> Path:
    """Write ``benchmarks/results/<name>.json`` with the machine description attached."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"{name}.json"
    payload = dict(payload)
    payload["machine"] = machine_info()
    out.write_text(json.dumps(payload, indent=2, sort_keys=False) + "\n")
    return out


@contextlib.contextmanager
def baseline_checkout(rev: str | None):
    """The package at git revision ``rev`` as a temporary worktree (its root, to put first on
    ``PYTHONPATH``), removed afterwards; ``None`` when ``rev`` is ``None``."""
    if rev is None:
        yield None
        return
    root = Path(__file__).resolve().parents[1]
    path = Path(tempfile.mkdtemp(prefix="baseline_")) / "package"
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(path), rev],
        check=True,
        cwd=root,
        capture_output=True,
    )
    try:
        yield path
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(path)], cwd=root, check=False)
