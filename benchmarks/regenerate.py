"""Regenerate every recorded result from the current code, in one command.

    python benchmarks/regenerate.py            # every run below, in order (hours on 2 cores)
    python benchmarks/regenerate.py --list     # the plan: each command and the files it writes
    python benchmarks/regenerate.py --only discrepancy_wind,motors

Each run is one benchmark command and the files of ``benchmarks/results/`` it writes; every
JSON records the machine and the commit it ran on (``_machine.py``), and this script prints,
at the end, which files were rewritten and which commit wrote them. The options are those the
recorded files were made with (``benchmarks/README.md``). Kept on purpose and never rewritten:
``stlsq_cores1_*_slow_machine.json`` (a run on a slower day, for the spread it shows). Runs
that need what this machine may not have say so and are skipped: ``profile_stlsq`` needs Linux
``perf``; ``device_full`` (``benchmarks/device.sh``) a GPU.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: name -> (command after ``python``, result files it writes, what it needs or None).
RUNS: dict[str, tuple[list[str], list[str], str | None]] = {
    "stlsq": (["bench_stlsq.py"], ["stlsq.json", "stlsq.png"], None),
    "stlsq_cores1": (
        ["bench_stlsq.py", "--cores", "1"],
        ["stlsq_cores1.json", "stlsq_cores1.png"],
        None,
    ),
    "first_call": (
        ["bench_stlsq.py", "--first-call-only", "--baseline", "8cb0836"],
        ["first_call.json"],
        None,
    ),
    "first_call_cores1": (
        ["bench_stlsq.py", "--first-call-only", "--cores", "1"],
        ["first_call_cores1.json"],
        None,
    ),
    "stlsq_profile": (["profile_stlsq.py"], ["stlsq_profile.json"], "perf"),
    "stlsq_profile_cores1": (
        ["profile_stlsq.py", "--cores", "1"],
        ["stlsq_profile_cores1.json"],
        "perf",
    ),
    "scaling": (["bench_scaling.py"], ["scaling.json"], None),
    "simulator": (["bench_simulator.py"], ["simulator.json"], None),
    "refine": (["bench_refine.py"], ["refine.json", "refine.png", "refine_adjoint.json"], None),
    "refine_regimes": (
        ["bench_refine_regimes.py"],
        ["refine_regimes.json", "refine_regimes.png"],
        None,
    ),
    "refine_greybox": (["bench_refine_greybox.py"], ["refine_greybox.json"], None),
    "control": (["bench_control.py"], ["control_lqr.json", "control_lqr.png"], None),
    "derivatives": (
        ["bench_derivatives.py", "--seeds", "3"],
        ["derivatives.json", "derivatives.png"],
        None,
    ),
    "lhs_default": (["bench_lhs_default.py", "--seeds", "5"], ["lhs_default.json"], None),
    "discrepancy_detection": (
        ["bench_discrepancy.py", "--seeds", "10", "--null-seeds", "20"],
        ["discrepancy_detection.json", "discrepancy_detection.png"],
        None,
    ),
    "discrepancy_integral": (
        ["bench_discrepancy.py", "--integral", "--seeds", "10", "--null-seeds", "40"],
        ["discrepancy_integral.json"],
        None,
    ),
    "discrepancy_nulls": (
        ["bench_discrepancy.py", "--nulls", "--seeds", "20"],
        ["discrepancy_nulls.json"],
        None,
    ),
    "discrepancy_nulls_pairs": (
        ["bench_discrepancy.py", "--nulls", "--pairs", "--seeds", "20"],
        ["discrepancy_nulls_pairs.json"],
        None,
    ),
    "discrepancy_mixture": (
        ["bench_discrepancy.py", "--mixture", "--seeds", "5"],
        ["discrepancy_mixture.json"],
        None,
    ),
    "discrepancy_processing": (
        ["bench_discrepancy.py", "--processing", "--seeds", "20"],
        ["discrepancy_processing.json"],
        None,
    ),
    "discrepancy_wind": (
        ["bench_discrepancy.py", "--wind", "--seeds", "10"],
        ["discrepancy_wind.json"],
        None,
    ),
    "design": (["bench_design.py", "--seeds", "3"], ["design.json"], None),
    "generic": (["bench_generic.py", "--seeds", "20"], ["generic.json"], None),
    "long_log": (["bench_long_log.py", "--baseline", "cb75ae1"], ["long_log.json"], None),
    "motors": (["bench_motors.py"], ["motors.json"], None),
    "rotor_dynamics": (["bench_rotor_dynamics.py"], ["rotor_dynamics.json"], None),
    "openblas_threads": (["bench_openblas.py", "--repeats", "3"], ["openblas_threads.json"], None),
    "cli": (["bench_cli.py"], ["cli.json"], None),
    "device_small": (["bench_device.py"], ["device_small.json"], None),
    "device_full": (["bench_device.py"], ["device_full.json"], "gpu"),
}

#: Recorded files that no run rewrites, kept for what they show.
ARCHIVED = ("stlsq_cores1_2026-12-20_slow_machine.json",)


def _missing(need: str | None) -> str:
    """Why this machine cannot do a run ("" when it can)."""
    if need == "perf" and shutil.which("perf") is None:
        return "needs Linux perf"
    if need == "gpu":
        import jax

        if not any(d.platform == "gpu" for d in jax.devices()):
            return "needs a GPU (benchmarks/device.sh)"
    return ""


def _commit(path: Path) -> str:
    try:
        return json.loads(path.read_text()).get("machine", {}).get("commit", "")[:12]
    except (OSError, ValueError, AttributeError):
        return ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--list", action="store_true", help="print the plan and exit")
    ap.add_argument("--only", default="", help="comma-separated run names (see --list)")
    args = ap.parse_args(argv)
    names = [n for n in args.only.split(",") if n] or list(RUNS)
    unknown = [n for n in names if n not in RUNS]
    if unknown:
        ap.error(f"unknown run(s) {', '.join(unknown)}; known: {', '.join(RUNS)}")
    if args.list:
        for n in names:
            cmd, files, need = RUNS[n]
            extra = f"  (needs {need})" if need else ""
            print(f"{n}: python benchmarks/{' '.join(cmd)} -> {', '.join(files)}{extra}")
        return 0
    results = Path(os.environ.get("SINDYJAX_RESULTS_DIR", HERE / "results"))
    done, skipped, failed = [], [], []
    for n in names:
        cmd, files, need = RUNS[n]
        why = _missing(need)
        if why:
            skipped.append(f"{n} ({why})")
            continue
        env = dict(os.environ)
        if n.startswith("device_"):
            env["SINDYJAX_DEVICE_SIZE"] = n.split("_", 1)[1]
        t0 = time.time()
        print(f"[{n}] python benchmarks/{' '.join(cmd)}", flush=True)
        rc = subprocess.run([sys.executable, str(HERE / cmd[0]), *cmd[1:]], cwd=ROOT, env=env)
        (done if rc.returncode == 0 else failed).append(n)
        print(f"[{n}] exit {rc.returncode} after {time.time() - t0:.0f} s", flush=True)
    for n in done:
        for f in RUNS[n][1]:
            if f.endswith(".json"):
                print(f"  {f}: commit {_commit(results / f) or '?'}")
    if skipped:
        print("skipped: " + "; ".join(skipped))
    if failed:
        print("FAILED: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
