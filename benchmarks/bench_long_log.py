"""``sindyjax discover`` on long logs: wall time and peak memory against the log's length.

Flights of the built-in simulator at 200 Hz (5 ms) with a hidden linear drag of 0.2 1/s and
0.1% state noise, from 10^4 samples (50 s) to 10^6 (83 min; the hour is 720,001). Each length
is one fresh ``sindyjax discover --data LOG.npz --json`` process: its wall time (imports and
compilation included; a warm-up run on a short log comes first), its peak resident memory,
what it named and the drag it read. With ``--baseline REV`` the same logs also run on the
package as it was at the git revision REV (a temporary worktree first on ``PYTHONPATH``),
alternating, so the two columns are measured on the same machine in the same state.

    python benchmarks/bench_long_log.py [--samples 10001 100001 ...] [--baseline REV]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import baseline_checkout, write_result

ROOT = Path(__file__).resolve().parents[1]
DRAG = 0.2

_RUN = """
import json, resource, sys, time
t0 = time.perf_counter()
from sindyjax.cli._main import main
import sindyjax
rc = main(["discover", "--data", sys.argv[1], "--json", sys.argv[2]])
print(json.dumps({
    "rc": rc,
    "seconds_in_process": time.perf_counter() - t0,
    "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    "package": sindyjax.__file__,
}))
"""


def _simulate(path: Path, n: int) -> None:
    subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from sindyjax.cli._main import main; raise SystemExit(main(sys.argv[1:]))",
            "simulate",
            "--out",
            str(path),
            "--samples",
            str(n),
            "--effect",
            f"linear_drag={DRAG}",
            "--noise",
            "0.001",
            "--quiet",
        ],
        check=True,
        cwd=ROOT,
    )


def _discover(log: Path, report: Path, pythonpath: str | None) -> dict:
    env = dict(os.environ)
    # Python's bytecode cache as a user has it (a sandbox may set this; every process would
    # then compile the modules it imports again).
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", _RUN, str(log), str(report)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
        cwd=log.parent,  # not the repository: its sindyjax would shadow the baseline's
    )
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"discover failed on {log}:\n{out.stderr[-3000:]}")
    stats = json.loads(out.stdout.strip().splitlines()[-1])
    rep = json.loads(report.read_text())
    named = [e["name"] for e in rep["effects"]]
    drag = next((e for e in rep["effects"] if e["name"] == "linear_drag"), None)
    readings = {} if drag is None else {k: v["value"] for k, v in drag["physical"].items()}
    return {
        "wall_s": round(wall, 2),
        "peak_rss_gb": round(stats["peak_rss_gb"], 3),
        "status": rep["status"],
        "named": named,
        "linear_drag": readings,
        "max_reading_error": max((abs(v - DRAG) / DRAG for v in readings.values()), default=None),
        "package": stats["package"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--samples", type=int, nargs="+", default=[10_001, 100_001, 300_001, 720_001, 1_000_001]
    )
    ap.add_argument("--baseline", help="also run the package at this git revision")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp, baseline_checkout(args.baseline) as old:
        tmp = Path(tmp)
        # One run of each package first, so that neither is timed on an empty
        # compilation cache (each length still compiles its own programs).
        warm = tmp / "warm.npz"
        _simulate(warm, 2001)
        _discover(warm, tmp / "warm.json", None)
        if old is not None:
            _discover(warm, tmp / "warm.json", str(old))
        for n in args.samples:
            log = tmp / f"log{n}.npz"
            _simulate(log, n)
            row = {"samples": n, "duration_min": round((n - 1) * 0.005 / 60, 2)}
            row["current"] = _discover(log, tmp / "now.json", None)
            if old is not None:
                row["baseline"] = _discover(log, tmp / "old.json", str(old))
                row["speedup"] = round(row["baseline"]["wall_s"] / row["current"]["wall_s"], 2)
            print(json.dumps(row), flush=True)
            rows.append(row)
            log.unlink()
    big = [r for r in rows if r["samples"] >= 100_000]
    per_1e5 = [r["current"]["wall_s"] / (r["samples"] / 1e5) for r in big]
    write_result(
        "long_log",
        {
            "problem": (
                "sindyjax discover on built-in simulator flights at 200 Hz with a hidden linear "
                f"drag of {DRAG} 1/s and 0.1% state noise; one fresh process per log (imports "
                "and compilation included)"
            ),
            "baseline": args.baseline,
            "rows": rows,
            "seconds_per_1e5_samples": [round(v, 2) for v in per_1e5],
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
