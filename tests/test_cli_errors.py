"""Bad input to the command line: exit code and one-line message per case, before any work.

Most cases are caught by the standard-library front end (``sindyjax.cli._args`` / ``_io``)
before JAX is imported; ``test_front_end_never_imports_jax`` proves that in a fresh process.
"""

import dataclasses
import inspect
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import sindyjax as sj
from sindyjax.cli import _args, _io
from sindyjax.cli import _simulate as sim_mod
from sindyjax.cli._main import main
from sindyjax.data._logs import flight_columns


def _write_csv(path, cols, sep=","):
    names = list(cols)
    with open(path, "w") as fh:
        fh.write(sep.join(names) + "\n")
        np.savetxt(fh, np.column_stack([cols[n] for n in names]), delimiter=sep, fmt="%.17g")


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    """A short simulated log (101 samples, no dx) and its broken variants."""
    d = tmp_path_factory.mktemp("bad")
    flight = sj.quadcopter.simulate(jax.random.key(0), config=sj.quadcopter.FlightConfig(101))
    base = {k: v for k, v in flight_columns(flight).items() if not k.startswith("dx")}
    _write_csv(d / "ok.csv", base)
    cols = dict(base)
    cols["beat1"] = cols.pop("beta1")
    _write_csv(d / "beat1.csv", cols)
    _write_csv(d / "semicolon.csv", base, sep=";")
    _write_csv(d / "ms.csv", {**base, "t": base["t"] * 1000})
    rng = np.random.default_rng(0)
    jitter = base["t"] + rng.uniform(-1e-3, 1e-3, base["t"].shape) * (np.arange(101) > 0)
    _write_csv(d / "jitter.csv", {**base, "t": jitter})
    rep = dict(base, t=base["t"].copy())
    rep["t"][5] = rep["t"][4]
    _write_csv(d / "repeat.csv", rep)
    (d / "a_file").write_text("not a folder\n")
    (d / "a_folder").mkdir()
    return d


def _cases(d):
    ok, out = str(d / "ok.csv"), str(d / "o.json")
    fit = ["fit", "--data", ok, "--json", out]
    sim = ["simulate", "--out", str(d / "s.csv"), "--samples", "11"]
    ctl = ["control", "--data", ok, "--json", out]
    return [
        # (argv, exit code, message fragment)
        (fit + ["--option", "bogus=3", "--derivative", "integral"], 2,
         "'bogus' is not an option of --derivative integral; its keys: form, window"),
        (fit + ["--option", "width=61"], 2, "choose --derivative explicitly"),
        (fit + ["--option", "order=x", "--derivative", "finite_difference"], 2,
         "--option order takes an integer; got 'x'"),
        (fit + ["--option", "width"], 2, "--option expects KEY=VALUE"),
        (fit + ["--validate", ok], 2, "--validate needs --refine"),
        (["fit", "--data", str(d / "missing.csv")], 2, "missing.csv: no such file"),
        (["fit", "--data", str(d / "a_folder")], 2, "a_folder: is not a file"),
        (["fit", "--data", ok, "--json", str(d / "a_file" / "fit.json")], 2,
         "a_file exists and is not a folder"),
        (["fit", "--data", ok, "--json", str(d / "a_folder")], 2, "is a folder; give a file name"),
        (["fit", "--data", ok, "--json", "/sys/sindyjax_test.json"], 2,
         "cannot write in folder /sys"),
        (["fit", "--data", ok, "--json", "/proc/nodir/fit.json"], 2, "cannot create folder"),
        (["fit", "--data", str(d / "beat1.csv")], 2,
         "'beta1' is missing (found 'beat1': rename it to 'beta1')"),
        (["fit", "--data", str(d / "ms.csv")], 2,
         "the median step of t is 5 s, implausible for a quadcopter log; if t is in ms, "
         "pass --time-unit ms"),
        (["fit", "--data", str(d / "repeat.csv")], 2,
         "not strictly increasing at data row 6 (t = 0.02 after 0.02)"),
        (["fit", "--data", str(d / "jitter.csv"), "--derivative", "spectral"], 2,
         "t is not uniformly sampled (median step"),
        (fit + ["--threshold", "nan"], 2, "--threshold must be a non-negative number; got nan"),
        (sim + ["--effect", "linear_drag=nan"], 2,
         "--effect linear_drag=nan: each value must be in [0, 5] (1/s)"),
        (sim + ["--effect", "quadratic_drag=-0.1"], 2, "each value must be in [0, 5] (1/m)"),
        (sim + ["--effect", "motor_lag=inf"], 2, "must be in [0, 0.5] (s)"),
        (sim + ["--effect", "ground_effect=2"], 2, "each value must be in [0, 1.5] (1 (gain))"),
        (sim + ["--effect", "wind=0,20,0"], 2, "each value must be in [-15, 15] (m/s)"),
        (sim + ["--effect", "torque_bias=nan"], 2, "each value must be any finite number (N m)"),
        (sim + ["--effect", "linear_drag=1,2"], 2, "--effect linear_drag takes 1 or 3 values"),
        (sim + ["--effect", "gusts=1"], 2, "unknown effect 'gusts'; known effects: linear_drag,"),
        (sim + ["--samples", "1"], 2, "--samples must be at least 2"),
        (sim + ["--noise", "-0.1"], 2, "--state-noise must be a non-negative number"),
        (ctl + ["--q", "1,2"], 2, "--q needs 1 or 12 values"),
        (ctl + ["--climb-time", "100"], 2, "--climb-time (100.0 s) must be shorter"),
        (ctl + ["--altitude", "-1"], 2, "--altitude must be positive"),
        (["reproduce", "--flights", "0", "--no-figures"], 2, "--flights must be at least 1"),
        (["reproduce", "--out", str(d / "a_file")], 2, "a_file: exists and is not a folder"),
        (["discover", "--data", ok, "--effects", "bogus"], 2, "unknown effect(s) bogus; known:"),
        (["discover", "--data", ok, "--alpha", "2"], 2, "--alpha is a significance level"),
        (["design", "--data", ok, "--report", str(d / "nope.json"), "--out", str(d / "p.csv")],
         2, "nope.json: no such file; write it with `sindyjax discover"),
        (["design", "--data", ok, "--report", ok, "--out", str(d / "p.csv"), "--box", "2", "-1",
          "3"], 2, "--box X Y ZMAX must be positive metres"),
        (["design", "--data", ok, "--report", ok, "--out", str(d / "p.csv"), "--waypoints", "1"],
         2, "--waypoints must be at least 2"),
    ]  # fmt: skip


def test_bad_input_table(d, capsys):
    for argv, code, fragment in _cases(d):
        assert main(argv) == code, argv
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and fragment in lines[0], (argv, err)
        assert "np.float64" not in err and "Traceback" not in err
        assert not (d / "o.json").exists()  # nothing half-written
    assert not list(d.glob(".*"))  # no temporary files left behind


def test_argparse_errors_exit_2(capsys):
    for argv in (["fit"], ["simulate", "--out", "x.csv", "--vehicle", "boeing"], ["nope"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    assert "invalid choice: 'boeing'" in capsys.readouterr().err


def test_front_end_never_imports_jax(d):
    """--help, argument errors and path errors answer without importing JAX (or NumPy)."""
    code = f"""
import sys
from sindyjax.cli._main import main
for argv in (["--help"], ["fit", "--help"], ["fit"]):
    try:
        main(argv)
    except SystemExit:
        pass
assert main(["fit", "--data", {str(d / "ok.csv")!r}, "--json", {str(d / "a_file" / "x")!r}]) == 2
assert main(["simulate", "--out", "x.csv", "--effect", "linear_drag=-1"]) == 2
print(sorted(m for m in ("jax", "numpy", "equinox") if m in sys.modules))
"""
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ)
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == "[]"


def test_help_lists_defaults_units_and_keys(capsys):
    for cmd, texts in {
        "reproduce": ["(default: 0)", "(default: 20)", "(default: reproduce_out)", "0.01 = 1%"],
        "discover": [
            "(default: 0.0001)",
            "in s (default: 0.25)",
            "(ground effect) (default: 0.033)",
        ],
        "simulate": ["Rolling Spider", "excitation added", "linear_drag (1 or 3 values, 1/s"],
        "fit": ["integral: form, window, span", "savitzky_golay: window_length, polyorder"],
        "control": [
            "(default 1e6 for a beta log",
            "1 for a motor-level log",
            "hover altitude in m (default: 1.0)",
        ],
    }.items():
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        for text in texts:
            assert text in out, (cmd, text)


def test_vocabularies_match_the_functions_they_feed():
    fields = {f.name for f in dataclasses.fields(sj.quadcopter.Effects)}
    assert set(_args.EFFECTS) == fields == set(sj.quadcopter.EFFECT_NAMES)
    assert _args.EFFECT_ALIASES == sj.quadcopter.EFFECT_ALIASES
    for name, (size, unit, lo, hi) in _args.EFFECTS.items():
        spec = sj.quadcopter.EFFECT_NAMES[name]
        assert spec["shape"] == ((3,) if size == 3 else ()) and spec["unit"] == unit
        assert tuple(spec["range"]) == (lo, hi)
        assert np.shape(getattr(sj.quadcopter.Effects(), name)) == spec["shape"]
    # The discovery catalogue names its effects in the same vocabulary.
    assert {e.name for e in sj.quadcopter.discovery.catalogue()} == fields

    def kw(fn):
        return {
            p.name: p.default
            for p in inspect.signature(fn).parameters.values()
            if p.kind is p.KEYWORD_ONLY
        }

    keys = _args.OPTION_KEYS
    assert set(keys["integral"]) == set(kw(sj.integral_regression))
    assert set(keys["weak"]) == set(kw(sj.weak_regression))
    diff = kw(sj.differentiate)
    pointwise = {m: k for m, k in keys.items() if m in sj.data.DERIVATIVE_METHODS}
    assert set(pointwise) == set(sj.data.DERIVATIVE_METHODS)
    assert set().union(*pointwise.values()) == set(diff)
    defaults = kw(sj.integral_regression) | kw(sj.weak_regression) | diff
    for opts in keys.values():
        for key, kind in opts.items():
            assert defaults[key] is None or isinstance(defaults[key], kind), key
    assert set(keys) == set(sj.data.REGRESSION_METHODS)


def test_sampling_warnings_and_uniform_time(d, capsys, tmp_path):
    out = tmp_path / "j.json"
    assert main(["fit", "--data", str(d / "jitter.csv"), "--json", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "time steps jitter" in err and "--uniform-time" in err and "ms, spread" in err
    jittered = np.asarray(json.loads(out.read_text())["xi"])
    argv = ["fit", "--data", str(d / "jitter.csv"), "--uniform-time", "--json", str(out)]
    assert main(argv + ["--quiet"]) == 0
    assert capsys.readouterr().err == ""
    uniform = np.asarray(json.loads(out.read_text())["xi"])
    assert main(["fit", "--data", str(d / "ok.csv"), "--json", str(out), "--quiet"]) == 0
    clean = np.asarray(json.loads(out.read_text())["xi"])
    # The jittered stamps of a uniformly sampled log bias the fit; --uniform-time undoes it up
    # to its rate estimate (slope of 101 stamps with 0.58 ms jitter: ~1e-3 relative).
    nz = clean != 0

    def worst(xi):
        return np.max(np.abs(xi - clean)[nz] / np.abs(clean[nz]))

    assert np.array_equal(uniform != 0, nz) and worst(uniform) < 3e-3 < 0.05 < worst(jittered)
    # Milliseconds read as such give the seconds log back.
    argv = ["fit", "--data", str(d / "ms.csv"), "--time-unit", "ms", "--json", str(out)]
    assert main(argv + ["--quiet"]) == 0
    np.testing.assert_allclose(json.loads(out.read_text())["xi"], clean, rtol=1e-9, atol=1e-12)


def test_outputs_get_their_folders_and_writes_are_atomic(d, tmp_path, monkeypatch, capsys):
    out = tmp_path / "new" / "sub" / "fit.json"
    assert main(["fit", "--data", str(d / "semicolon.csv"), "--json", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["n_samples"] == 101  # the ';' log read as the ',' one
    # A write that fails half-way leaves the old file and no temporary file.
    target = tmp_path / "keep.txt"
    target.write_text("old")

    def broken(tmp):
        tmp.write_text("half")
        raise OSError(28, "No space left on device", str(tmp))

    with pytest.raises(OSError):
        _io.write_with(target, broken)
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == [
        "keep.txt",
        "new",
    ]

    # Every OSError is one line with exit code 1.
    def full(path, flight):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(sim_mod, "save_flight", full)
    assert main(["simulate", "--out", str(tmp_path / "s.csv"), "--samples", "11"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("sindyjax simulate: error: ") and err.endswith("No space left on device")
    assert "\n" not in err and not (tmp_path / "s.csv").exists()
