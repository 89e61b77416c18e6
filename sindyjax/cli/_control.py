"""``sindyjax control``: flight log -> model -> trim -> linearisation -> LQR -> closed loop.

Identifies the paper's structure from a log (masked STLSQ on the paper's library with the
template of eq 26, or classical STLSQ with ``--classical``), finds the hover trim, linearises
(eqs 40-42), tests controllability, designs the LQR (eqs 43-44, default ``Q = I12``,
``R = 1e6 I4``) and flies ``beta = trim - K (x - x_ref)`` on the built-in nonlinear plant
(Rolling Spider) to a 1 m hover, reporting whether and how fast it settles (2% band).

Derivatives: the log's ``dx1..dx12`` columns when present; otherwise
``sindyjax.data.differentiate`` with ``--derivative-method`` (pointwise estimates, which ignore
that inputs are held between samples; adequate at the paper's 200 Hz).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _weights(text: str | None, n: int, default: float, name: str) -> np.ndarray:
    if text is None:
        return default * np.eye(n)
    try:
        vals = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise ValueError(
            f"--{name} must be one number (a multiple of the identity) or {n} comma-separated "
            f"diagonal entries; got {text!r}."
        ) from None
    if len(vals) == 1:
        vals = vals * n
    if len(vals) != n:
        raise ValueError(f"--{name} needs 1 or {n} values (diagonal); got {len(vals)}.")
    if not all(np.isfinite(vals)):
        raise ValueError(f"--{name} values must be finite; got {text!r}.")
    return np.diag(vals)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sindyjax control``."""
    parser.add_argument("--data", required=True, help="flight log (CSV or NPZ, sindyjax schema)")
    parser.add_argument(
        "--classical",
        action="store_true",
        help="classical STLSQ over all 16 x 12 coefficients (Listing A1) instead of the masked fit",
    )
    parser.add_argument("--threshold", type=float, default=1e-3, help="STLSQ lambda (1e-3)")
    parser.add_argument(
        "--q",
        default=None,
        help="state weight: one number (times I12) or 12 comma-separated diagonal entries (1)",
    )
    parser.add_argument(
        "--r",
        default=None,
        help="input weight: one number (times I4) or 4 comma-separated diagonal entries (1e6)",
    )
    parser.add_argument(
        "--free-attitude",
        action="store_true",
        help="solve for pitch and roll at the trim as well (models with constant forces)",
    )
    parser.add_argument("--altitude", type=float, default=1.0, help="hover altitude in m (1)")
    parser.add_argument(
        "--duration", type=float, default=80.0, help="closed-loop flight duration in s (80)"
    )
    parser.add_argument(
        "--climb-time", type=float, default=0.0, help="smooth climb duration in s (0 = step)"
    )
    parser.add_argument(
        "--derivative-method",
        default="finite_difference",
        help="how to estimate derivatives when the log has no dx columns "
        "(a sindyjax.data.differentiate method; default finite_difference)",
    )
    parser.add_argument("--json", required=True, help="write the result here (JSON)")


def _derivatives(flight, method: str) -> tuple[np.ndarray, str]:
    if flight.dx is not None:
        return np.asarray(flight.dx), "log (dx1..dx12 columns)"
    from .. import data

    differentiate = getattr(data, "differentiate", None)
    if differentiate is not None:
        dx = differentiate(flight.x, flight.t, method=method)
        return np.asarray(dx), f"sindyjax.data.differentiate(method={method!r})"
    # Second-order central differences (one-sided at the ends) on the logged times.
    dx = np.gradient(np.asarray(flight.x), np.asarray(flight.t), axis=0, edge_order=2)
    return dx, "numpy.gradient (second-order central differences)"


def run(args: argparse.Namespace) -> int:
    """Run ``sindyjax control``; returns the exit code."""
    import jax.numpy as jnp

    from .. import data, model

    path = Path(args.data)
    if not path.exists():
        raise FileNotFoundError(f"no such flight log: {path}")
    if not args.threshold >= 0:
        raise ValueError(f"--threshold must be non-negative; got {args.threshold}.")
    for name in ("altitude", "duration"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name} must be positive; got {getattr(args, name)}.")
    if args.climb_time < 0:
        raise ValueError(f"--climb-time must be non-negative; got {args.climb_time}.")
    Q = _weights(args.q, 12, 1.0, "q")
    R = _weights(args.r, 4, 1e6, "r")

    flight = data.load_flight(path)
    dx, dx_source = _derivatives(flight, args.derivative_method)
    xi = model.fit_paper_model(
        flight.x, flight.beta, jnp.asarray(dx), classical=args.classical, threshold=args.threshold
    )

    design = model.design_lqr(xi, Q, R, free_attitude=args.free_attitude)
    controllable = bool(design.controllable)
    out = {
        "data": str(path),
        "method": "classical" if args.classical else "masked",
        "threshold": args.threshold,
        "derivatives": dx_source,
        "n_terms": int(np.sum(np.asarray(xi) != 0)),
        "xi": np.asarray(xi).tolist(),
        "trim": np.asarray(design.trim.u).tolist(),
        "trim_state": np.asarray(design.trim.x).tolist(),
        "trim_residual": float(design.trim.residual_norm),
        "trim_exact": bool(design.trim.success),
        "A": np.asarray(design.A).tolist(),
        "B": np.asarray(design.B).tolist(),
        "controllable": controllable,
        "controllability_measure": float(design.controllability),
        "Q_diag": np.diag(Q).tolist(),
        "R_diag": np.diag(R).tolist(),
        "lqr_ok": bool(design.lqr_ok),
    }
    if not args.classical:
        phys = model.physical_parameters(xi)
        out["physical_parameters"] = {
            "mass_kg": [float(phys.mass_x), float(phys.mass_y), float(phys.mass_z)],
            "gravity_scale": float(phys.gravity_scale),
            "inertia_kg_m2": [float(phys.ixx), float(phys.iyy), float(phys.izz)],
        }
    if design.lqr_ok:
        K = np.asarray(design.K)
        out["K"] = K.tolist()
        out["closed_loop_poles"] = sorted(
            (
                [z.real, z.imag]
                for z in np.linalg.eigvals(np.asarray(design.A) - np.asarray(design.B) @ K)
            ),
            key=lambda z: z[0],
        )
        result = model.fly_closed_loop(
            design.K,
            design.trim.u,
            altitude=args.altitude,
            climb_time=args.climb_time,
            duration=args.duration,
        )
        out["closed_loop"] = model.closed_loop_summary(result)
        out["closed_loop"]["plant"] = "sindyjax.quadcopter.rolling_spider() (no hidden effects)"
        out["closed_loop"]["settling_definition"] = (
            "first time after which the altitude stays within 2% of the target until the end"
        )
    else:
        # Say why, from the checked solver.
        try:
            model.lqr(design.A, design.B, Q, R)
            reason = "the Riccati solve failed"
        except ValueError as err:
            reason = str(err)
        out["K"] = None
        out["lqr_error"] = reason
        out["closed_loop"] = None
    Path(args.json).write_text(json.dumps(out, indent=1))
    cl = out["closed_loop"]
    print(
        f"{out['method']} fit, {out['n_terms']} terms; trim beta1 = {out['trim'][0]:.6g} N; "
        f"controllable: {controllable} (measure {out['controllability_measure']:.3g})"
    )
    if cl is None:
        print(f"no LQR: {out['lqr_error']}")
    else:
        st = cl["settling_time_s"]
        print(
            f"closed loop: settled {cl['settled']}"
            + (f" in {st:.2f} s" if st is not None else "")
            + f", final altitude {cl['final_altitude_m']:.4f} m; wrote {args.json}"
        )
    return 0
