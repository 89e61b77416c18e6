"""Entry point of the ``sindyjax`` console script.

Each subcommand lives in its own module ``sindyjax.cli._<name>`` exposing
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported lazily so that
``sindyjax --help`` is fast and JAX is configured (float64) before any array is made.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "reproduce": "the paper's experiment: simulate, fit classical and masked SINDy, report",
    "simulate": "write a simulated flight log (CSV/NPZ)",
    "fit": "fit the paper's structure to a flight log",
    "control": "identify, trim, linearise, design an LQR and fly the closed loop",
    "discover": "find, name and add effects missing from the model",
}


def _load(name: str):
    try:
        return importlib.import_module(f"sindyjax.cli._{name}")
    except ModuleNotFoundError as err:
        if err.name == f"sindyjax.cli._{name}":
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every available subcommand."""
    parser = argparse.ArgumentParser(
        prog="sindyjax", description="Differentiable system identification in JAX."
    )
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"sindyjax {__version__}")
    parser.add_argument(
        "--float32",
        action="store_true",
        help="compute in float32 (default float64; the paper's problem is ill-conditioned)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_text in SUBCOMMANDS.items():
        mod = _load(name)
        if mod is None:
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    import jax

    parser = build_parser()
    args = parser.parse_args(argv)
    jax.config.update("jax_enable_x64", not args.float32)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except (ValueError, FileNotFoundError) as err:
        print(f"sindyjax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
