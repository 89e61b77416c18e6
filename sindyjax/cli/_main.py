"""Entry point of the ``sindyjax`` console script.

The parsers (:mod:`sindyjax.cli._args`) and the path checks (:mod:`sindyjax.cli._io`) use the
standard library only, so ``sindyjax --help``, a bad argument or a bad output path answers in
milliseconds. Only then is JAX imported and configured (float64, the persistent compilation
cache) and the command's implementation ``sindyjax.cli._<command>`` imported and run.

Exit codes: 0 success, 1 an operating-system error (disk full, permission lost while writing),
2 bad input (arguments, files, values), as argparse does.
"""

from __future__ import annotations

import os

# This process is sindyjax's own, so it may set process state the library must not: one
# OpenBLAS thread for jaxlib's CPU LAPACK kernels (SciPy's OpenBLAS, loaded at the first
# factorisation), set before numpy or JAX load; an explicit user setting is kept. Measured in
# benchmarks/results/openblas_threads.json and the README's runtime notes.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# XLA's C++ log to fatal messages only: every executable jaxlib 0.9 loads from a cache logs an
# error that its compiler's tuning flags (+prefer-no-gather) are "not supported on the host"
# that compiled it, which a warm run would print each time. Errors that matter raise in Python.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import atexit  # noqa: E402
import gc  # noqa: E402
import importlib  # noqa: E402
import importlib.metadata  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from ._args import build_parser, check_arguments
from ._io import prepare_paths

__all__ = ["cache_dir", "console", "main"]


def cache_dir() -> Path | None:
    """The persistent compilation cache folder, or ``None`` when ``SINDYJAX_NO_CACHE`` is set.

    ``$SINDYJAX_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/sindyjax/jax``, else
    ``~/.cache/sindyjax/jax``.
    """
    if os.environ.get("SINDYJAX_NO_CACHE", "") not in ("", "0"):
        return None
    if os.environ.get("SINDYJAX_CACHE_DIR"):
        return Path(os.environ["SINDYJAX_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "sindyjax" / "jax"


def _configure_jax(float32: bool, use_cache: bool) -> bool:
    """float64 unless ``--float32``; the persistent compilation cache unless turned off.

    The cache is set up only in a fresh process (the console script, where JAX is not imported
    yet); a Python caller of :func:`main` keeps its own JAX configuration. JAX never caches a
    program holding a host callback, and every ``equinox.error_if`` check is one, so the cached
    mode also sets ``EQX_ON_ERROR=nan`` (unless the user set it): a failed in-program check then
    gives NaN, which the commands detect and report (``--no-cache`` keeps the checks' own
    messages). Every compiled program is cached (no minimum compile time or size). Returns
    whether the cache is on.
    """
    fresh = "jax" not in sys.modules
    folder = cache_dir() if use_cache and fresh else None
    if folder is not None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            folder = None
    if folder is not None:
        os.environ.setdefault("EQX_ON_ERROR", "nan")
    import jax

    jax.config.update("jax_enable_x64", not float32)
    if folder is None:
        return False
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    # The command's own programs, traced and lowered once, not on every run (see
    # sindyjax.cli._programs): the persistent cache above saves XLA's compilation only.
    # SINDYJAX_NO_PROGRAMS=1 keeps JAX's cache only (the benchmark's comparison).
    from . import _programs

    try:
        if os.environ.get("SINDYJAX_NO_PROGRAMS", "") in ("", "0"):
            _programs.enable(folder / "programs")
    except OSError:
        _programs.enable(None)
    return True


def _lapack_without_scipy_linalg() -> None:
    """Load SciPy's ``cython_blas`` and ``cython_lapack`` extension modules without the rest
    of :mod:`scipy.linalg`.

    jaxlib's CPU LAPACK kernels take their function pointers from these two modules, which it
    imports the first time a program with a factorisation is lowered: on every run, warm or
    cold, since JAX's persistent cache skips only XLA's compilation. Importing them the usual
    way runs ``scipy.linalg``'s ``__init__`` (0.19 s on the 2-core benchmark machine, a sixth
    of a warm ``sindyjax fit``); loaded on their own they take 10 ms. A later
    ``import scipy.linalg`` finds them in :data:`sys.modules` and works as usual. Anything
    unexpected (SciPy missing, another layout) leaves the usual import to happen.
    """
    import importlib.machinery
    import importlib.util

    try:
        spec = importlib.util.find_spec("scipy")  # the top-level package only: imports nothing
        if spec is None or spec.origin is None or "scipy.linalg" in sys.modules:
            return
        folder = Path(spec.origin).parent / "linalg"
        for stem in ("cython_blas", "cython_lapack"):
            name = f"scipy.linalg.{stem}"
            if name in sys.modules:
                continue
            paths = [folder / f"{stem}{ext}" for ext in importlib.machinery.EXTENSION_SUFFIXES]
            path = next((p for p in paths if p.is_file()), None)
            if path is None:
                return
            loader = importlib.machinery.ExtensionFileLoader(name, str(path))
            module_spec = importlib.util.spec_from_file_location(name, path, loader=loader)
            module = importlib.util.module_from_spec(module_spec)
            loader.exec_module(module)
            sys.modules[name] = module
        sys.meta_path.insert(0, _BindLapackModules())
    except Exception:  # noqa: BLE001 - an optimisation only: the usual import still works
        return


class _BindLapackModules:
    """Import hook for a later ``import scipy.linalg``: once the package has run, bind the two
    preloaded modules as its attributes (``scipy.linalg.cython_lapack``), as a normal import
    of the submodules would have. Removes itself at its first use."""

    def find_spec(self, name, path=None, target=None):
        if name != "scipy.linalg":
            return None
        import importlib.util

        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_and_bind(module):
            run(module)
            for stem in ("cython_blas", "cython_lapack"):
                setattr(module, stem, sys.modules[f"scipy.linalg.{stem}"])

        spec.loader.exec_module = exec_and_bind
        return spec


def _one_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror:
        where = f"{err.filename}: " if err.filename else ""
        return f"{where}{err.strerror}"
    text = str(err).strip()
    # equinox's runtime errors carry a traceback hint after the message; keep the message.
    return text.splitlines()[0] if text else type(err).__name__


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser(importlib.metadata.version("sindyjax"))
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    prog = f"sindyjax {args.command}"
    try:
        check_arguments(args.command, args)
        prepare_paths(args.command, args)
        if _OWN_PROCESS[0]:
            _lapack_without_scipy_linalg()
        args.cached = _configure_jax(args.float32, not args.no_cache)
        module = importlib.import_module(f"sindyjax.cli._{args.command}")
        if _OWN_PROCESS[0]:
            # The imports are done: the collector back on, everything imported so far in its
            # permanent generation (later collections look only at the command's objects).
            gc.freeze()
            gc.enable()
        return int(module.run(args) or 0)
    except ValueError as err:
        print(f"{prog}: error: {_one_line(err)}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"{prog}: error: {_one_line(err)}", file=sys.stderr)
        return 1
    except RuntimeError as err:
        if type(err).__name__ != "EquinoxRuntimeError":
            raise
        print(f"{prog}: error: {_one_line(err)}", file=sys.stderr)
        return 2


# Whether this process is the console script's (set by console()): a Python caller of main()
# keeps its own garbage collector and imports.
_OWN_PROCESS = [False]


def console() -> None:
    """The ``sindyjax`` console script: :func:`main`, then a fast exit of the process.

    After the command has returned its exit code (every output file written and closed), the
    standard streams are flushed and the ``atexit`` handlers run (JAX's: waiting for pending
    effects, releasing the backend; logging's; temporary folders'), then the process ends with
    :func:`os._exit`, skipping the interpreter's teardown of every module and object, which
    after JAX has been used takes longer than a warm command's own work (measured 0.5-0.6 s of
    a 2 s warm ``sindyjax fit``, see ``benchmarks/results/cli.json``). An exception that
    escapes :func:`main` (a bug) takes the normal exit, with its traceback.

    Two more settings of this process only, each measured on a warm ``sindyjax fit`` pinned
    to one core of the benchmark machine (1.35 s mean before): the garbage collector is off
    while JAX, equinox and sindyjax import (their long-lived objects made it run full
    collections that freed nothing; -0.1 to -0.2 s), then back on with the imported objects
    frozen; and SciPy's LAPACK modules load without the rest of :mod:`scipy.linalg`
    (:func:`_lapack_without_scipy_linalg`; -0.1 s).
    """
    _OWN_PROCESS[0] = True
    gc.disable()
    code = main()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing left to flush
            pass
    atexit._run_exitfuncs()
    os._exit(code)


if __name__ == "__main__":
    console()
