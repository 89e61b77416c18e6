"""Benchmark: wall time of every ``sindyjax`` command, cold (empty compilation cache) and warm.

Each command runs as a user runs it, a fresh ``sindyjax`` process, in a temporary folder with
``SINDYJAX_CACHE_DIR`` pointing at a private cache: first with the cache emptied (cold: import,
tracing, XLA compilation, run), then again with the cache filled by that run (warm: import,
loading the compiled programs, run), and once with ``--no-cache`` (the pre-cache behaviour).
The ratio cold / warm is the cache's gain. The cache holds JAX's persistent compilation cache
and the command's own programs (``sindyjax/_programs.py``: compiled executables keyed by
everything their trace depends on, so a warm run neither traces nor lowers them); the warm run
with ``SINDYJAX_NO_PROGRAMS=1`` (JAX's cache only: every program traced and lowered again, XLA's
compilation loaded) shows what the programs add. Also measured: ``sindyjax --help``; per
command, the import times of JAX and of the command's implementation
(``sindyjax.cli._<command>``, JAX included), which no cache removes, and the number of programs
a warm run still lowers; and a warm ``fit`` on a log of another length in the same row bucket
(zero-row padding lets the STLSQ program be reused).

Results: ``benchmarks/results/cli.json`` (with the machine and its load average).

Run: ``python benchmarks/bench_cli.py [COMMAND ...]`` (``SINDYJAX_SMALL=1``:
one warm repeat instead of two). With command names only those are rerun and merged into the
existing results file; the file is rewritten after every command, so a run cut short keeps
what it measured.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _machine import RESULTS, write_result  # noqa: E402

SMALL = os.environ.get("SINDYJAX_SMALL") == "1"
REPEATS = 1 if SMALL else 3  # warm runs (the best is kept)
COLD_REPEATS = 1 if SMALL else 2  # cold runs, each on an emptied cache (the best is kept)
EXE = [sys.executable, "-m", "sindyjax.cli._main"]

COMMANDS = {
    "simulate": ["simulate", "--out", "sim.csv"],
    "fit": ["fit", "--data", "flight.csv", "--json", "fit.json"],
    "control": ["control", "--data", "flight.csv", "--json", "control.json"],
    "discover": ["discover", "--data", "drag.csv", "--json", "report.json"],
    "reproduce": ["reproduce", "--flights", "2", "--out", "figs", "--json", "figs/r.json"],
}


def _run(argv: list[str], env: dict, cwd: Path) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    res = subprocess.run(EXE + argv, env=env, cwd=cwd, capture_output=True, text=True)
    return time.perf_counter() - t0, res.returncode, res.stderr.strip().splitlines()[-1:]


def _python(code: str, env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    return time.perf_counter() - t0


def _programs(argv: list[str], env: dict, cwd: Path) -> int:
    """How many programs a (warm) run traces and lowers: JAX's compile log, one line each
    (the persistent cache saves only XLA's compilation, never the tracing and lowering)."""
    logged = dict(env, JAX_LOG_COMPILES="1")
    res = subprocess.run(EXE + argv, env=logged, cwd=cwd, capture_output=True, text=True)
    return res.stderr.count("Finished jaxpr to MLIR module conversion")


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="bench_cli_"))
    cache = work / "cache"
    env = dict(os.environ, SINDYJAX_CACHE_DIR=str(cache), SINDYJAX_NO_CACHE="")
    env.pop("EQX_ON_ERROR", None)
    # Python's bytecode cache as a user has it (a sandbox may set this; every run would then
    # compile sindyjax's modules again, cold and warm alike).
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    load = os.getloadavg()
    for argv in (
        ["simulate", "--out", "flight.csv", "--seed", "1", "--noise", "0.001", "--no-derivatives"],
        ["simulate", "--out", "short.csv", "--seed", "5", "--noise", "0.001", "--no-derivatives",
         "--samples", "1901"],
        ["simulate", "--out", "drag.csv", "--seed", "2", "--effect", "linear_drag=0.3"],
    ):  # fmt: skip
        _, rc, err = _run(argv + ["--quiet"], env, work)
        assert rc == 0, err
    only = sys.argv[1:] or list(COMMANDS)
    old = RESULTS / "cli.json"
    results = json.loads(old.read_text()) if sys.argv[1:] and old.exists() else {"commands": {}}
    results.pop("machine", None)
    results.update(
        help_s=min(_run(["--help"], env, work)[0] for _ in range(3)),
        import_jax_s=_python("import jax", env),
        import_fit_implementation_s=_python("import sindyjax.cli._fit", env),
        load_average_at_start=list(load),
        note=(
            f"fresh processes, private cache; cold = best of {COLD_REPEATS} runs on an emptied "
            f"cache, warm = best of {REPEATS} reruns; the machine is shared (see load averages)"
        ),
    )
    for name in only:
        argv = COMMANDS[name]
        colds = []
        for _ in range(COLD_REPEATS):
            shutil.rmtree(cache, ignore_errors=True)
            colds.append(_run(argv + ["--quiet"], env, work))
        cold, rc, err = min(colds)
        warm = [_run(argv + ["--quiet"], env, work) for _ in range(REPEATS)]
        jax_only_env = dict(env, SINDYJAX_NO_PROGRAMS="1")
        _run(argv + ["--quiet"], jax_only_env, work)  # fills JAX's cache for the plain programs
        jax_only = [_run(argv + ["--quiet"], jax_only_env, work) for _ in range(REPEATS)]
        no_cache, rc_nc, _ = _run(argv + ["--quiet", "--no-cache"], env, work)
        row = {
            "argv": ["sindyjax", *argv],
            "cold_s": cold,
            "warm_s": min(w[0] for w in warm),
            "warm_jax_cache_only_s": min(w[0] for w in jax_only),
            "no_cache_s": no_cache,
            "exit_codes": [rc, *(w[1] for w in warm + jax_only), rc_nc],
            "cache_mb": sum(p.stat().st_size for p in cache.rglob("*") if p.is_file()) / 2**20,
        }
        row["cold_over_warm"] = row["cold_s"] / row["warm_s"]
        row["cold_over_warm_jax_cache_only"] = row["cold_s"] / row["warm_jax_cache_only_s"]
        row["program_files"] = len(list((cache / "programs").glob("*.program")))
        if rc != 0:
            row["error"] = err
        # What no cache removes: importing JAX and the command's implementation (both in
        # fresh processes; the implementation's time includes JAX's).
        row["import_jax_s"] = _python("import jax", env)
        # As the console process imports: the collector off (cli/_main.py), SciPy's LAPACK
        # modules preloaded.
        row["import_implementation_s"] = _python(
            "import gc; gc.disable(); from sindyjax.cli import _main; "
            f"_main._lapack_without_scipy_linalg(); import sindyjax.cli._{name}",
            env,
        )
        row["programs_lowered_warm"] = _programs(argv + ["--quiet"], env, work)
        # cold = warm + XLA compilation, so cold / warm >= 3 needs warm <= compilation / 2;
        # a warm run can never beat its imports: the best ratio any cache could give.
        row["compile_s"] = row["cold_s"] - row["warm_s"]
        row["warm_after_imports_s"] = row["warm_s"] - row["import_implementation_s"]
        row["best_possible_ratio"] = row["cold_s"] / row["import_implementation_s"]
        if name == "fit":
            other = ["fit", "--data", "short.csv", "--json", "short.json", "--quiet"]
            row["warm_other_length_s"] = _run(other, env, work)[0]
        row["load_average"] = list(os.getloadavg())
        results["commands"][name] = row
        write_result("cli", results)
        print(
            f"{name:9s} cold {row['cold_s']:6.2f} s  warm {row['warm_s']:6.2f} s  "
            f"({row['cold_over_warm']:.1f}x; JAX's cache only "
            f"{row['warm_jax_cache_only_s']:.2f} s, {row['cold_over_warm_jax_cache_only']:.1f}x)"
            f"  --no-cache {row['no_cache_s']:6.2f} s" + (f"  ERROR {err}" if rc else ""),
            flush=True,
        )
    print(f"--help {results['help_s']:.3f} s; import jax {results['import_jax_s']:.2f} s")
    results["load_average_at_end"] = list(os.getloadavg())
    print(write_result("cli", results))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
