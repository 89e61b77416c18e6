"""``sindyjax fit``: fit the paper's structure (16 candidates, 12 equations) to flight logs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

_METHOD_CHOICES = (
    "auto",
    "given",
    "finite_difference",
    "savitzky_golay",
    "spectral",
    "smoothed_finite_difference",
    "integral",
    "weak",
)


def _parse_options(items: list[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--option expects KEY=VALUE (e.g. order=4); got {item!r}.")
        key, value = (s.strip() for s in item.split("=", 1))
        low = value.lower()
        if low in ("true", "false"):
            out[key] = low == "true"
        elif low == "none":
            out[key] = None
        else:
            try:
                out[key] = int(value)
            except ValueError:
                try:
                    out[key] = float(value)
                except ValueError:
                    out[key] = value
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``sindyjax fit``."""
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        metavar="FLIGHT",
        help="flight log(s) (.csv/.npz, the sindyjax schema); several logs are fitted together "
        "without differencing across their boundaries",
    )
    p.add_argument(
        "--derivative",
        choices=_METHOD_CHOICES,
        default="auto",
        help="how the left-hand side is formed: 'auto' (default) uses the logged derivatives "
        "when every log has dx1..dx12, else the held-input integral form; 'weak' is weak SINDy; "
        "the others are pointwise derivative estimates",
    )
    p.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option of the chosen method, e.g. order=4, window_length=21, width=61, "
        "form=difference, window=200 (repeatable)",
    )
    p.add_argument("--threshold", type=float, default=1e-3, help="STLSQ threshold (paper: 1e-3)")
    p.add_argument(
        "--classical",
        action="store_true",
        help="classical SINDy on all 16x12 candidates (default: the paper's template Xi0)",
    )
    p.add_argument("--max-iter", type=int, default=10, help="STLSQ rounds (paper: 10)")
    p.add_argument("--json", metavar="OUT", help="write the result as JSON to this file")
    p.add_argument(
        "--refine",
        action="store_true",
        help="refine the fit by trajectory matching (sindyjax.model refinement) and report it",
    )
    p.add_argument(
        "--validate",
        metavar="OTHER",
        help="held-out flight log for the refinement's validation errors (with --refine)",
    )
    p.add_argument("--quiet", action="store_true", help="do not print the equations")


def _r2(a, b, xi):
    a, b, xi = np.asarray(a), np.asarray(b), np.asarray(xi)
    res = b - a @ xi
    ss_res = np.sum(res**2, axis=0)
    ss_tot = np.sum((b - b.mean(0)) ** 2, axis=0)
    return np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), 1.0)


def fit_logs(
    flights,
    method: str = "auto",
    threshold: float = 1e-3,
    classical: bool = False,
    max_iter: int = 10,
    **options,
) -> dict:
    """Fit the paper's library to flights; the JSON-ready core of ``sindyjax fit``.

    Returns:
        ``{"xi", "derivative", "equations", "threshold", "masked", "n_flights", "n_samples",
        "n_rows", "n_terms", "r2"}`` (``r2``: per equation, on the regression rows).
    """
    import jax.numpy as jnp

    from .. import identification, quadcopter
    from ..data import flight_segments, regression, resolve_method
    from ..model import paper_model

    segs = flight_segments(flights)
    used = resolve_method(segs, method)
    a, b = regression(segs, quadcopter.paper_theta, used, **options)
    if a.shape[1] != 16 or b.shape[1] != 12:
        raise ValueError("sindyjax fit expects 12 states and 4 inputs (the paper's quadcopter).")
    mask = None if classical else jnp.asarray(quadcopter.paper_mask())
    xi = identification.stlsq(a, b, threshold, mask=mask, max_iter=max_iter)
    xi_np = np.asarray(xi)
    return {
        "xi": xi_np.tolist(),
        "derivative": used,
        "derivative_options": options,
        "equations": paper_model(xi).equations(),
        "threshold": threshold,
        "masked": not classical,
        "n_flights": len(segs),
        "n_samples": int(sum(f.t.shape[0] for f in segs)),
        "n_rows": int(a.shape[0]),
        "n_terms": int(np.count_nonzero(xi_np)),
        "r2": _r2(a, b, xi).tolist(),
    }


def run(args: argparse.Namespace) -> int:
    """Run ``sindyjax fit``; returns the exit code."""
    from ..data import load_flight

    if args.validate and not args.refine:
        raise ValueError("--validate needs --refine (it is the refinement's held-out flight).")
    if args.threshold < 0:
        raise ValueError(f"--threshold must be non-negative; got {args.threshold}.")
    flights = [load_flight(p) for p in args.data]
    options = _parse_options(args.option)
    report = fit_logs(
        flights,
        args.derivative,
        args.threshold,
        args.classical,
        args.max_iter,
        **options,
    )
    report["data"] = [str(p) for p in args.data]
    if args.refine:
        try:
            from ..model._refine import refine_report
        except ModuleNotFoundError as err:
            if err.name != "sindyjax.model._refine":
                raise
            raise ValueError(
                "refinement is not available in this installation (sindyjax.model._refine is "
                "missing); run without --refine."
            ) from None
        if len(flights) != 1:
            raise ValueError("--refine refines on one flight; pass a single --data log.")
        validate = load_flight(args.validate) if args.validate else None
        mask = None if args.classical else _paper_mask()
        from ..quadcopter import paper_library

        report.update(
            refine_report(
                flights[0],
                np.asarray(report["xi"]),
                mask,
                validate=validate,
                library=paper_library(),
            )
        )
    if not args.quiet:
        print(
            f"derivative: {report['derivative']}  masked: {report['masked']}  "
            f"terms: {report['n_terms']}  rows: {report['n_rows']}"
        )
        for line in report["equations"]:
            print(line)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
        if not args.quiet:
            print(f"wrote {args.json}", file=sys.stderr)
    return 0


def _paper_mask():
    from ..quadcopter import paper_mask

    return paper_mask()
