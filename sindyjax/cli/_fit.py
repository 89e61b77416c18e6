"""``sindyjax fit``: fit the paper's structure (16 candidates, 12 equations) to flight logs.

The fit is :func:`sindyjax.fit` on the paper's library with :class:`sindyjax.STLSQ` (masked
by the template of eq 26 unless ``--classical``), the one fit path of the package; the rows
are built by :func:`sindyjax.data.regression_rows` (the same left-hand sides as ``sj.fit``).
The regression rows are padded with zero rows to a bucket size (:func:`bucket`) before STLSQ:
zero rows change neither the least-squares solutions nor the column norms, so the result is the
same (``tests/test_fit_cli.py`` checks it) while one compiled STLSQ program, kept in the
persistent compilation cache, serves every log whose row count falls in the same bucket.

The JSON's ``"status"`` is the :class:`~sindyjax.Status` name of the first stage that failed
(the fit: ``singular`` for a rank-deficient library; with ``--refine`` the refinement:
``not_converged``, ``diverged``), else ``"successful"``; a failure also prints its message on
stderr.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from .. import quadcopter
from ..data import RegressionRows, regression_rows
from ..data._integral import length_bucket
from ..identification import STLSQ
from ..model import fit
from ..quadcopter import paper_model
from ._args import parse_options
from ._common import (
    CliError,
    Progress,
    first_failed,
    load_logs,
    motor_fit,
    motor_level,
    report_status,
    require_finite,
    write_json,
)

__all__ = ["bucket", "fit_logs", "pad_rows", "run"]


def bucket(rows: int) -> int:
    """Row count after padding: the next power of two up to 1024, then multiples of 1024
    (the buckets of the rows program's flight lengths, :func:`sindyjax.data._integral.
    length_bucket`)."""
    return length_bucket(rows)


def _r2(a, b, xi):
    res = b - a @ xi
    ss_res = np.sum(res**2, axis=0)
    ss_tot = np.sum((b - b.mean(0)) ** 2, axis=0)
    return np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), 1.0)


def pad_rows(rows: RegressionRows) -> RegressionRows:
    """``rows`` with zero rows appended up to :func:`bucket` rows (the fit is unchanged)."""
    # On the host in NumPy, then jax.device_put (jnp.asarray of a NumPy array runs a small
    # "stage" program): as jnp calls these were five tiny programs (zeros, concatenate, dtype
    # conversion) traced, lowered and looked up in the compilation cache on every run.
    a, b = np.asarray(rows.a), np.asarray(rows.b)
    pad = bucket(a.shape[0]) - a.shape[0]
    a = np.concatenate([a, np.zeros((pad, a.shape[1]), a.dtype)])
    b = np.concatenate([b, np.zeros((pad, b.shape[1]), b.dtype)])
    a, b = jax.device_put(a), jax.device_put(b)
    return RegressionRows(a, b, rows.method, rows.n_flights, rows.n_samples)


def fit_logs(
    flights,
    method: str = "auto",
    threshold: float = 1e-3,
    classical: bool = False,
    max_iter: int = 10,
    **options,
) -> dict:
    """Fit the paper's library to flights with :func:`sindyjax.fit`; the JSON-ready core of
    ``sindyjax fit`` (and of ``sindyjax control``, so both give the same model).

    Returns:
        ``{"status", "xi", "derivative", "derivative_options", "equations", "threshold",
        "masked", "n_flights", "n_samples", "n_rows", "n_terms", "r2"}`` (``status``: the
        fit's :class:`~sindyjax.Status` name, ``"singular"`` for a rank-deficient library;
        ``r2``: per equation, on the regression rows before padding).
    """
    library = quadcopter.paper_library()
    rows = regression_rows(flights, library, method, **options)
    if rows.a.shape[1] != 16 or rows.b.shape[1] != 12:
        raise ValueError("sindyjax fit expects 12 states and 4 inputs (the paper's quadcopter).")
    mask = None if classical else quadcopter.paper_mask()
    model = fit(pad_rows(rows), library, STLSQ(threshold, max_iter=max_iter), mask=mask)
    xi = np.asarray(model.xi)
    require_finite("the fitted coefficients", xi)
    a, b = np.asarray(rows.a), np.asarray(rows.b)
    return {
        "status": model.info.status_name,
        "xi": xi.tolist(),
        "derivative": rows.method,
        "derivative_options": options,
        "equations": paper_model(xi).equations(),
        "threshold": threshold,
        "masked": not classical,
        "n_flights": rows.n_flights,
        "n_samples": rows.n_samples,
        "n_rows": int(a.shape[0]),
        "n_terms": int(np.count_nonzero(xi)),
        "r2": _r2(a, b, xi).tolist(),
    }


def _fmt(err) -> str:
    return "all windows diverged" if err is None else f"{err:.4g}"


def _print_refinement(report: dict) -> None:
    """The refinement's outcome: which model is returned and the validation error of both."""
    val, ref = report["validation"], report["refined"]
    on = {
        "held-out": "the held-out log",
        "training": "the training log (no --validate)",
        "cross-validation": "blocked cross-validation of the training log (no --validate)",
    }.get(val["on"], val["on"])
    print(
        f"refinement: {ref['status']} after {ref['iterations']} iterations; validation error "
        f"on {on}: STLSQ start {_fmt(val['traj_error'])}, refined "
        f"{_fmt(val['traj_error_refined'])}"
    )
    selected = report.get("selected")
    if selected is None:  # a report without a selection: say which one predicts better
        e0, e1 = val["traj_error"], val["traj_error_refined"]
        better = e1 is not None and (e0 is None or e1 < e0)
        print(
            "refined model (lower validation error):"
            if better
            else "refined model (NOT better than the STLSQ start on validation; prefer the start):"
        )
        lines = paper_model(np.asarray(ref["xi"], dtype=float)).equations()
    else:
        print(
            f"selected: {selected} ("
            + ("the refined model predicts the validation data better)"
               if selected == "refined"
               else "refinement did not improve the validation error; the STLSQ start is kept)")
            + ":"
        )  # fmt: skip
        lines = report["equations"]
    for line in lines:
        print(line)


def refine_report(*args, **kwargs) -> dict:
    """:func:`sindyjax.refine_report`, imported at the first call (only with ``--refine``):
    refinement pulls in diffrax, optimistix, optax and lineax, about 0.5 s of a 2-3 s warm
    ``sindyjax fit`` (``python -X importtime``)."""
    from ..model import refine_report as report

    return report(*args, **kwargs)


def _with_refinement(report: dict, flight, validate, classical: bool) -> dict:
    """``report`` with the refinement merged in (:func:`sindyjax.refine_report`): the selected
    model's ``xi``/``equations`` replace the start's, which stay under ``"stlsq"``."""
    refined = refine_report(
        flight,
        np.asarray(report["xi"]),
        None if classical else quadcopter.paper_mask(),
        validate=validate,
        library=quadcopter.paper_library(),
    )
    return {
        **report,
        "stlsq": {k: report[k] for k in ("xi", "equations", "status")},
        **refined,
        # The command's status: the first stage that failed (fit, then refinement).
        "status": first_failed(report["status"], refined["refined"]["status"]),
    }


def motor_report(fitted) -> dict:
    """The JSON of a motor-level fit: the fit's fields as ``sindyjax fit`` writes them for a
    beta log, plus ``"motor_map"`` (:meth:`sindyjax.MotorFit.to_dict`)."""
    model = fitted.model
    xi = np.asarray(model.xi)
    require_finite("the fitted coefficients", xi)
    info = model.info
    return {
        "status": info.status_name,
        "xi": xi.tolist(),
        "candidates": list(model.library.names),
        "derivative": info.derivative,
        "derivative_options": dict(info.derivative_options),
        "equations": model.equations(),
        "threshold": float(info.solver.threshold),
        "masked": True,
        "n_flights": info.n_flights,
        "n_samples": info.n_samples,
        "n_rows": info.n_rows,
        "n_terms": int(np.count_nonzero(xi)),
        "r2": list(info.r2),
        "motor_map": fitted.to_dict(),
    }


def _px4_estimate(paths) -> float | None:
    """PX4's own hover-thrust estimate of the first ULog among ``paths`` (else ``None``)."""
    from ..data import read_ulog
    from ..data._logs import is_ulog

    for path in paths:
        if is_ulog(path):
            return read_ulog(path)[1]["hover_thrust_estimate"]
    return None


def _run_motor(args: argparse.Namespace, flights) -> int:
    fitted = motor_fit(flights, args)
    report = {**motor_report(fitted), "data": list(args.data)}
    px4 = _px4_estimate(args.data)
    if px4 is not None:
        report["px4_hover_thrust_estimate"] = px4
    report_status(report["status"])
    if args.json:
        write_json(args.json, report)
    if not args.quiet:
        print(fitted.summary())
        if px4 is not None:
            print(f"  PX4's own hover_thrust_estimate over the same stretch: {px4:.4g}")
        lines = report["equations"]
        if fitted.rates_only:  # eqs 1-9 are not fitted: print the rate equations alone
            print("STLSQ model, rate equations 10-12 (inputs g1..g4: each motor's thrust curve):")
            lines = lines[9:]
        else:
            print("STLSQ model (inputs g1..g4: each motor's thrust curve):")
        for line in lines:
            print(line)
        if args.json:
            print(f"wrote {args.json}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run ``sindyjax fit``; returns the exit code."""
    options = parse_options(args.derivative, args.option)
    stages = ["read logs", "fit"] + (["refine"] if args.refine else [])
    with Progress(stages, args.quiet, "sindyjax fit") as bar:
        bar.next("read logs")
        flights = load_logs(args.data, args, args.derivative)
        validate = load_logs([args.validate], args)[0] if args.validate else None
        bar.next("fit")
        if args.rates_only and not motor_level(flights):
            raise CliError(
                "--rates-only fits a motor-level log (u, cmd or pwm columns, no beta); a log "
                "with beta1..beta4 is fitted in full: drop --rates-only."
            )
        if motor_level(flights):
            if args.classical or args.refine or options or args.derivative != "auto":
                raise CliError(
                    "a motor-level log (no beta columns) is fitted by the masked motor-level "
                    "model on held-input integral rows: drop --classical, --refine, "
                    "--derivative and --option."
                )
            return _run_motor(args, flights)
        fitted = fit_logs(
            flights, args.derivative, args.threshold, args.classical, args.max_iter, **options
        )
        report = {**fitted, "data": list(args.data)}
        if args.refine:
            bar.next("refine (trajectory matching)")
            report = _with_refinement(report, flights[0], validate, args.classical)
    report_status(report["status"])
    if args.json:
        write_json(args.json, report)
    if not args.quiet:
        print(
            f"derivative: {report['derivative']}  masked: {report['masked']}  "
            f"terms: {report['n_terms']}  rows: {report['n_rows']}"
        )
        print("STLSQ model:")
        for line in report.get("stlsq", report)["equations"]:
            print(line)
        if args.refine:
            _print_refinement(report)
        if args.json:
            print(f"wrote {args.json}")
    return 0
