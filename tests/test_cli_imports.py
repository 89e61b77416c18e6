"""What a command imports: only what its path uses (every import is paid again by a warm run).

``sindyjax simulate`` needs the plant, the simulator and the log writer: not diffrax (only the
simulator's tsit5/dopri8 integrators use it), not scipy.optimize, and not the identification
and model layers that ``sindyjax.quadcopter`` loads lazily with the paper's library and fit.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

HEAVY = ("diffrax", "scipy.optimize", "sindyjax.identification", "sindyjax.model")


@pytest.mark.slow
def test_simulate_imports_only_its_path(tmp_path):
    out = tmp_path / "s.csv"
    code = f"""
import sys
from sindyjax.cli._main import main
assert main(["simulate", "--out", {str(out)!r}, "--samples", "11", "--no-cache", "--quiet"]) == 0
print(sorted(m for m in {HEAVY!r} if m in sys.modules))
"""
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ)
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == "[]"
    # The log it wrote is the simulator's flight (11 samples of the schema's columns).
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data.shape == (11,) and {"t", "x12", "beta4", "u4", "dx12"} <= set(data.dtype.names)
    np.testing.assert_allclose(np.diff(data["t"]), 0.005, rtol=1e-12)


def test_lazy_quadcopter_names_resolve_to_their_modules():
    import sindyjax.quadcopter as qc
    from sindyjax.quadcopter import _identify, _library

    assert qc.paper_theta is _library.paper_theta and qc.STATE_NAMES is _library.STATE_NAMES
    assert qc.paper_fit is _identify.paper_fit and "paper_mask" in dir(qc)


def _console(argv, tmp_path):
    """The console script as a user runs it: a fresh process through ``console()``."""
    return subprocess.run(
        [sys.executable, "-m", "sindyjax.cli._main", *argv],
        capture_output=True, text=True, cwd=tmp_path, env=dict(os.environ),
    )  # fmt: skip


@pytest.mark.slow
def test_console_fast_exit_keeps_exit_codes_outputs_and_atexit(tmp_path):
    """``console()`` ends the process with ``os._exit`` after the command: the exit code
    must still be the command's, everything printed must arrive (also into a pipe, which
    Python buffers), the files must be complete, and ``atexit`` handlers must have run."""
    res = _console(["simulate", "--out", "s.csv", "--samples", "11", "--no-cache"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "s.csv" in res.stdout  # the summary line, printed into a pipe
    data = np.genfromtxt(tmp_path / "s.csv", delimiter=",", names=True)
    assert data.shape == (11,)
    # A value error after JAX ran: exit code 2 with its message.
    res = _console(["simulate", "--out", "b.csv", "--effect", "linear_drag=-1"], tmp_path)
    assert res.returncode == 2 and "linear_drag" in res.stderr
    # An output-path error: exit code 2 before JAX.
    res = _console(["fit", "--data", "s.csv", "--json", "s.csv/x.json"], tmp_path)
    assert res.returncode == 2 and "error" in res.stderr
    # --help exits 0 through argparse's SystemExit (the normal exit).
    res = _console(["--help"], tmp_path)
    assert res.returncode == 0 and "simulate" in res.stdout
    # atexit handlers still run before the fast exit (here one registered before the command).
    code = (
        "import atexit, sys; from sindyjax.cli import _main; "
        f"atexit.register(lambda: open({str(tmp_path / 'hook')!r}, 'w').write('ran')); "
        "sys.argv = ['sindyjax', 'simulate', '--out', 'h.csv', '--samples', '5', '--no-cache', "
        "'--quiet']; _main.console()"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "hook").read_text() == "ran"
    assert np.genfromtxt(tmp_path / "h.csv", delimiter=",", names=True).shape == (5,)


def _lowered(stderr: str) -> list[str]:
    """The programs a run lowered (JAX's compile log), each name without the key suffix
    that sindyjax._programs gives the programs it keeps."""
    key = "Finished jaxpr to MLIR module conversion jit("
    names = [ln.split(key)[1].split(")")[0] for ln in stderr.splitlines() if key in ln]
    return [re.sub(r"_[0-9a-f]{12}$", "", n) for n in names]


@pytest.mark.slow
def test_a_warm_discover_lowers_no_eager_programs_and_then_nothing(tmp_path):
    """A cold run lowers each of its programs once, none per jnp op: the discovery rows are
    one program for the paper's columns and every single-setting effect, one per effect with
    a setting grid. A warm run loads every program from the cache folder and lowers nothing
    (the programs' LAPACK kernels then run in a process that never lowered a factorisation),
    and its report is the cold run's, byte for byte; so are those of a run whose program files
    were deleted (JAX's own cache kept) and of the warm run after it."""
    cache = tmp_path / "cache"
    env = dict(os.environ, SINDYJAX_CACHE_DIR=str(cache), JAX_LOG_COMPILES="1")
    log = tmp_path / "drag.csv"
    cmd = [sys.executable, "-m", "sindyjax.cli._main"]
    sim = ["simulate", "--out", str(log), "--samples", "801", "--effect", "linear_drag=0.3"]
    subprocess.run([*cmd, *sim, "--quiet"], check=True, env=env)

    def discover(name):
        out = tmp_path / f"{name}.json"
        res = subprocess.run(
            [*cmd, "discover", "--data", str(log), "--json", str(out), "--quiet"],
            capture_output=True,
            text=True,
            env=env,
        )
        assert res.returncode == 0, res.stderr
        return out.read_bytes(), _lowered(res.stderr)

    report, names = discover("cold")
    eager = {"sin", "cos", "add", "multiply", "subtract", "stack", "squeeze", "matmul"}
    eager |= {"dynamic_slice", "broadcast_in_dim", "concatenate"}
    assert not eager & set(names), names
    # No program of a built-in effect's own terms (_linear_drag_terms, _one, ...).
    assert not [n for n in names if n.startswith("_") and n.endswith("_terms") or n == "_one"]
    # The logged-derivative rows, the confirming integral rows, the motor lag's terms.
    assert names.count("catalogue_features") == 1, names
    assert names.count("_flight_rows") == 1, names
    assert names.count("effect_terms") == 1, names
    assert len(list((cache / "programs").glob("*.program"))) >= 5
    warm, names = discover("warm")
    assert names == [] and warm == report
    shutil.rmtree(cache / "programs")
    assert discover("rebuilt")[0] == report
    assert discover("warm2") == (report, [])


@pytest.mark.slow
def test_console_loads_lapack_without_scipy_linalg_and_restores_the_collector(tmp_path):
    """The console script's own process loads SciPy's LAPACK modules without the rest of
    ``scipy.linalg`` and keeps the garbage collector off only while importing: the fit (QR and
    Cholesky through jaxlib's LAPACK kernels) equals the same fit run in this process, the
    collector is on again after the command, and a later ``import scipy.linalg`` works with
    the module already loaded."""
    import json

    from sindyjax.cli._main import main

    log = str(tmp_path / "f.csv")
    assert main(["simulate", "--out", log, "--samples", "401", "--no-cache", "--quiet"]) == 0
    assert main(["fit", "--data", log, "--json", str(tmp_path / "ref.json"), "--quiet"]) == 0
    probe = tmp_path / "probe"
    code = f"""
import atexit, gc, sys
from sindyjax.cli import _main

def after():
    seen = "scipy.linalg" in sys.modules
    import numpy as np
    import scipy.linalg
    a = np.arange(12.0).reshape(4, 3) + np.eye(4, 3)
    q, r = scipy.linalg.qr(a, mode="economic")
    same = scipy.linalg.cython_lapack is sys.modules["scipy.linalg.cython_lapack"]
    ok = np.allclose(q @ r, a) and same
    open({str(probe)!r}, "w").write(f"{{seen}} {{ok}} {{gc.isenabled()}}")

atexit.register(after)
sys.argv = ["sindyjax", "fit", "--data", {log!r}, "--json", "out.json", "--no-cache", "--quiet"]
_main.console()
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert probe.read_text() == "False True True"
    ref = json.loads((tmp_path / "ref.json").read_text())
    out = json.loads((tmp_path / "out.json").read_text())
    np.testing.assert_allclose(out["xi"], ref["xi"], rtol=1e-12, atol=1e-12)
