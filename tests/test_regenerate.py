"""The one command that regenerates the recorded results covers every script and every file."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))
import regenerate  # noqa: E402


def test_every_benchmark_script_has_a_run():
    scripts = {p.name for p in BENCH.glob("*.py")} - {"_machine.py", "regenerate.py"}
    used = {cmd[0] for cmd, _, _ in regenerate.RUNS.values()}
    assert scripts == used, scripts ^ used


def test_every_recorded_result_is_written_by_a_run_or_kept_on_purpose():
    recorded = {p.name for p in (BENCH / "results").iterdir()}
    written = {f for _, files, _ in regenerate.RUNS.values() for f in files}
    assert recorded - written == set(regenerate.ARCHIVED), recorded - written
    for name, (_, files, _) in regenerate.RUNS.items():
        # A run's JSON carries its name (bench scripts name the file they write).
        assert any(f.startswith(name.split("_cores")[0].split("_small")[0]) for f in files), name


def test_the_plan_lists_each_command_and_unknown_runs_are_refused(capsys):
    assert regenerate.main(["--list", "--only", "discrepancy_wind,motors"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out == [
        "discrepancy_wind: python benchmarks/bench_discrepancy.py --wind --seeds 10 -> "
        "discrepancy_wind.json",
        "motors: python benchmarks/bench_motors.py -> motors.json",
    ]
    with pytest.raises(SystemExit) as exc:
        regenerate.main(["--only", "nope"])
    assert exc.value.code == 2
    assert "unknown run(s) nope" in capsys.readouterr().err
