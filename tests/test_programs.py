"""Compiled programs kept on disk (sindyjax.cli._programs, the store the console script
installs in sindyjax._jit): same results as the plain jit, loaded
without tracing, a new program for anything that changes the trace, the plain path for what
cannot be described, and recovery from damaged or foreign files.

A new process is simulated by emptying the module's in-memory table: what is left is the
folder. The console script's own use (warm runs that trace nothing, the LAPACK kernels of a
loaded program) is tested in ``tests/test_cli_imports.py``.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sindyjax import _jit
from sindyjax.cli import _programs as programs

TRACES: list = []


@_jit.filter_jit
def _affine(x, a, shift, mode):
    TRACES.append(("affine", mode))
    y = jnp.linalg.solve(a, x) + shift  # a LAPACK kernel (getrf) in the program
    return {"y": y, "mode": mode, "rows": x.shape[0]}


@_jit.jit(static_argnames=("power",))
def _power(x, c, *, power):
    TRACES.append(("power", power))
    return c * x**power


@_jit.filter_jit
def _checked_sqrt(x):
    TRACES.append(("sqrt",))
    x = eqx.error_if(x, jnp.any(x < 0), "negative input")  # a host callback (EQX_ON_ERROR=raise)
    return jnp.sqrt(x)


def _plain_affine(*args):
    return eqx.filter_jit(_affine.fun)(*args)


@pytest.fixture
def folder(tmp_path):
    programs.enable(tmp_path / "programs")
    programs._MEMORY.clear()
    TRACES.clear()
    yield tmp_path / "programs"
    programs.enable(None)
    programs._MEMORY.clear()


def _new_process():
    programs._MEMORY.clear()


def _files(folder):
    return sorted(p.name for p in folder.glob("*.program"))


def _inputs(n=5, dtype=np.float64):
    rng = np.random.default_rng(n)
    a = (rng.normal(size=(n, n)) + n * np.eye(n)).astype(dtype)
    return rng.normal(size=n).astype(dtype), a


def test_off_by_default_and_identical_to_the_plain_jit(tmp_path):
    assert programs.enabled() is None and _jit.installed() is None
    x, a = _inputs()
    out = _affine(x, a, 0.5, "m")
    np.testing.assert_array_equal(out["y"], _plain_affine(x, a, 0.5, "m")["y"])
    np.testing.assert_allclose(out["y"], np.linalg.solve(a, x) + 0.5, rtol=1e-13)
    assert not list(tmp_path.rglob("*.program"))


def test_a_program_is_written_once_and_loaded_without_tracing(folder):
    x, a = _inputs()
    ref = _plain_affine(x, a, 0.5, "m")
    TRACES.clear()
    first = _affine(x, a, 0.5, "m")
    assert TRACES == [("affine", "m")] and len(_files(folder)) == 1
    _new_process()
    second = _affine(jnp.asarray(x), a, 0.5, "m")  # a jax.Array of the same type: same key
    assert TRACES == [("affine", "m")], "a program on disk must load without tracing"
    for out in (first, second):
        np.testing.assert_array_equal(out["y"], ref["y"])
        assert out["mode"] == "m" and out["rows"] == 5  # static outputs come back as they were
        assert isinstance(out["y"], jax.Array)
    assert len(_files(folder)) == 1


def test_every_change_of_the_trace_is_a_program_of_its_own(folder):
    """Static values (0.0 and -0.0 included), shapes, dtypes and weak types each key their
    own program; each result equals the plain jit's."""
    x, a = _inputs()
    x6, a6 = _inputs(6)
    x32, a32 = _inputs(5, np.float32)
    weak = jnp.asarray(1.0)  # a weakly typed scalar
    strong = jnp.asarray(1.0, dtype=jnp.float64)
    assert weak.weak_type and not strong.weak_type
    calls = [
        (x, a, 0.5, "m"),
        (x, a, 1.5, "m"),
        (x, a, 0.0, "m"),
        (x, a, -0.0, "m"),
        (x, a, 0.5, "n"),
        (x6, a6, 0.5, "m"),
        (x32, a32, 0.5, "m"),
        (x, a, weak, "m"),
        (x, a, strong, "m"),
    ]
    refs = [_plain_affine(*args)["y"] for args in calls]
    TRACES.clear()
    for k, (args, ref) in enumerate(zip(calls, refs, strict=True), start=1):
        out = _affine(*args)
        assert len(_files(folder)) == k and len(TRACES) == k, args[2:]
        np.testing.assert_array_equal(out["y"], ref)
        assert out["y"].dtype == ref.dtype
    _new_process()
    TRACES.clear()
    for args, ref in zip(calls, refs, strict=True):
        np.testing.assert_array_equal(_affine(*args)["y"], ref)
    assert TRACES == [], "every program loads from its own file"


def test_jax_jit_semantics_python_scalars_are_traced(folder):
    """For a jax.jit drop-in a Python float is a traced (weakly typed) argument: one program
    serves every value; a static argument keys its own; positional and keyword calls share."""
    x = np.linspace(-1.0, 2.0, 7)
    assert np.array_equal(_power(x, 2.0, power=3), 2.0 * x**3)
    assert np.array_equal(_power(x, c=-0.5, power=3), -0.5 * x**3)
    assert len(_files(folder)) == 1 and len(TRACES) == 1
    assert np.array_equal(_power(x, 2.0, power=2), 2.0 * x**2)
    assert len(_files(folder)) == 2
    _new_process()
    TRACES.clear()
    out = _power(x, 3.0, power=3)
    assert TRACES == [] and np.array_equal(out, 3.0 * x**3)
    assert out.dtype == np.float64  # the weak scalar did not change the array's dtype
    # float32 mode (the command's --float32; sindyjax.precision): a program of its own, for
    # the same NumPy argument, keyed on JAX's thread-local x64 setting.
    with jax.enable_x64(False):
        out32 = _power(x, 3.0, power=3)
    assert out32.dtype == np.float32 and len(_files(folder)) == 3 and len(TRACES) == 1
    np.testing.assert_allclose(out32, 3.0 * x**3, rtol=1e-6)


def test_what_cannot_be_described_takes_the_plain_path(folder):
    """A lambda or a closure as a static value or in a program's key, and a call inside a
    trace, run the plain jit and write nothing."""
    x, a = _inputs()
    scale = 2.0
    for mode in (lambda v: v, functools.partial(lambda v, s: v * s, s=scale)):
        out = _affine(x, a, 0.5, mode)
        np.testing.assert_array_equal(out["y"], _plain_affine(x, a, 0.5, mode)["y"])
    closed = _jit.filter_jit(lambda v: v * scale, key=(lambda: scale,))
    assert np.array_equal(closed(x), x * scale)
    inner = jax.jit(lambda v: _affine(v, a, 0.5, "m")["y"])(x)
    batched = jax.vmap(lambda v: _affine(v, a, 0.5, "m")["y"])(np.stack([x, 2 * x]))
    np.testing.assert_allclose(inner, np.linalg.solve(a, x) + 0.5, rtol=1e-13)
    np.testing.assert_allclose(batched[1], np.linalg.solve(a, 2 * x) + 0.5, rtol=1e-13)
    assert _files(folder) == []


def test_a_program_that_cannot_be_serialised_runs_from_memory(folder):
    """A host callback (equinox's raising check) cannot be written: the program runs, keeps its
    check, is traced once per process and leaves no file."""
    if os.environ.get("EQX_ON_ERROR", "raise") != "raise":
        pytest.skip("equinox's checks are not host callbacks in this mode")
    x = np.array([1.0, 4.0, 9.0])
    np.testing.assert_array_equal(_checked_sqrt(x), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(_checked_sqrt(2 * x), np.sqrt(2 * x))
    assert TRACES == [("sqrt",)] and _files(folder) == []
    with pytest.raises(Exception, match="negative input"):
        _checked_sqrt(-x)


def test_a_damaged_or_foreign_file_is_compiled_again(folder):
    x, a = _inputs()
    ref = _plain_affine(x, a, 0.5, "m")["y"]
    _affine(x, a, 0.5, "m")
    (path,) = folder.glob("*.program")
    for damage in (b"", b"not a pickle", path.read_bytes()[:100]):
        path.write_bytes(damage)
        _new_process()
        TRACES.clear()
        np.testing.assert_array_equal(_affine(x, a, 0.5, "m")["y"], ref)
        assert TRACES == [("affine", "m")], "a damaged file is traced and compiled again"
    _new_process()
    TRACES.clear()
    np.testing.assert_array_equal(_affine(x, a, 0.5, "m")["y"], ref)
    assert TRACES == [], "the rewritten file loads"


def test_the_least_recently_used_programs_are_removed(folder, monkeypatch):
    monkeypatch.setattr(programs, "_MAX_FILES", 2)
    x, a = _inputs()
    shifts = (1.0, 2.0, 3.0)
    names = []
    for k, shift in enumerate(shifts):
        _affine(x, a, shift, "m")
        (new,) = set(_files(folder)) - set(names)
        names.append(new)
        os.utime(folder / new, ns=(10**18 + k, 10**18 + k))  # distinct, ordered times
    assert _files(folder) == sorted(names[1:])
    _new_process()
    _affine(x, a, 2.0, "m")  # a load makes it the most recent
    os.utime(folder / names[1], ns=(2 * 10**18, 2 * 10**18))
    _affine(x, a, 4.0, "m")
    assert names[1] in _files(folder) and names[2] not in _files(folder)


def test_an_edited_source_file_changes_the_key(tmp_path):
    root = tmp_path / "pkg"
    (root / "sub").mkdir(parents=True)
    (root / "a.py").write_text("x = 1\n")
    (root / "sub" / "b.py").write_text("y = 2\n")
    before = programs._source_files(root)
    assert before == programs._source_files(root)
    (root / "sub" / "b.py").write_text("y = 3\n")  # same size, new time
    os.utime(root / "sub" / "b.py", ns=(1, 1))
    assert programs._source_files(root) != before
    files = programs._source_files()  # sindyjax's own files, all of them
    assert len(files) > 40 and any(f.startswith("identification/_stlsq.py:") for f in files)


class _Colour(enum.Enum):
    RED = 1


@dataclasses.dataclass(frozen=True)
class _Setting:
    name: str
    value: float
    fn: object


def test_descriptions_are_stable_and_refuse_what_is_not():
    d = programs.describe
    assert d({"b": 1, "a": (1.0, None)}) == d({"a": (1.0, None), "b": 1})
    assert d(1) != d(1.0) != d(True)
    assert d(0.1 + 0.2) != d(0.3)  # repr of a float is exact
    assert d(_Colour.RED) == f"enum:{__name__}._Colour.RED"
    assert d(_plain_affine) == f"global:{__name__}._plain_affine"
    assert d(_Setting("k", 2.0, _plain_affine)) == d(_Setting("k", 2.0, _plain_affine))
    assert d(functools.partial(_plain_affine, a=1)).startswith("partial(")
    assert d(_affine).startswith(f"program:{__name__}._affine")
    for bad in (lambda: 0, _Setting("k", 2.0, lambda: 0), object(), np.float64(1.0), np.sin):
        with pytest.raises(programs._Unstable):
            d(bad)

    def closure():
        return 0

    with pytest.raises(programs._Unstable):
        d(closure)
    tree = jax.tree.structure({"lib": _Setting("k", 1.0, _plain_affine), "x": 1.0})
    assert " at 0x" not in programs.describe_tree(tree)
