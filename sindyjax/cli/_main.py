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

import atexit  # noqa: E402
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
    return True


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
        args.cached = _configure_jax(args.float32, not args.no_cache)
        module = importlib.import_module(f"sindyjax.cli._{args.command}")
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


def console() -> None:
    """The ``sindyjax`` console script: :func:`main`, then a fast exit of the process.

    After the command has returned its exit code (every output file written and closed), the
    standard streams are flushed and the ``atexit`` handlers run (JAX's: waiting for pending
    effects, releasing the backend; logging's; temporary folders'), then the process ends with
    :func:`os._exit`, skipping the interpreter's teardown of every module and object, which
    after JAX has been used takes longer than a warm command's own work (measured 0.5-0.6 s of
    a 2 s warm ``sindyjax fit``, see ``benchmarks/results/cli.json``). An exception that
    escapes :func:`main` (a bug) takes the normal exit, with its traceback.
    """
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
