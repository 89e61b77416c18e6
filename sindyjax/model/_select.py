"""Never a worse model silently: refine, then keep whichever model predicts held-out data better.

:func:`refine_select` refines a start (e.g. the package's default masked STLSQ on cumulative
integral rows) and compares the start and the refined model by their multiple-shooting
simulation error (:func:`~sindyjax.trajectory_error`: windows simulated with the coefficients
fixed from fitted initial states) on data the refinement did not see:

* the ``validate`` flight when one is given (``on = "held-out"``);
* otherwise blocked cross-validation over the training flight's windows
  (``on = "cross-validation"``): the windows are split into ``folds`` contiguous blocks; for
  each block the refinement is rerun from the start with that block's windows weighted 0 and
  both models are scored on the block. The start itself was fitted on the whole flight
  (it saw every block), so the comparison favours the start: refinement is selected only when
  it wins despite that.

The refined model is selected only if its validation error is strictly lower, it diverges on
no more validation windows and its refinement did not diverge (``status`` other than
:attr:`~sindyjax.Status.diverged`; a ``not_converged`` refinement still never ends above its
start's loss, so the validation data decide); the selected model's validation error is
therefore never above the start's. Both errors, the choice and the noise floor (the
refinement's final loss, about the relative state-noise level) are reported by
:meth:`RefineSelection.to_dict` as JSON.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._status import Status
from .._typing import ArrayLike, Float
from ..data._flight import Flight
from ..identification._library import Library
from ._model import SINDyModel
from ._refine import RefineResult, refine, window_errors
from ._rollout import check_flight, check_window, resolve_model

__all__ = ["RefineSelection", "refine_report", "refine_select"]

_LOSS_DEFINITION = (
    "sqrt(mean(((x_sim - x) / std_j)^2)) over non-overlapping windows of `window` samples, "
    "each simulated from a fitted initial state under the held inputs"
)
_VALIDATION_DEFINITION = (
    "sqrt(mean(((x_sim - x) / std_j)^2)) over windows of `window` samples, each simulated with "
    "the coefficients fixed under the held inputs from an initial state fitted to that window "
    "(diverged windows left out and counted); on='cross-validation': pooled over contiguous "
    "blocks of the training flight's windows, the refinement rerun without each block"
)
_RULE = (
    "refined if its refinement did not diverge, it diverges on no more validation windows and "
    "its validation error is strictly below the start's, else the start (stlsq)"
)


def _json_matrix(a, keep=None) -> list:
    a = np.asarray(a, dtype=float)
    ok = np.isfinite(a) if keep is None else np.isfinite(a) & np.asarray(keep)
    return [[float(v) if k else None for v, k in zip(row, krow, strict=True)] for row, krow in
            zip(a, ok, strict=True)]  # fmt: skip


def _finite(v):
    return float(v) if np.isfinite(v) else None


@dataclasses.dataclass(frozen=True)
class RefineSelection:
    """Outcome of :func:`refine_select` (frozen).

    Attributes:
        selected: ``"refined"`` or ``"stlsq"`` (the start).
        model: the selected :class:`~sindyjax.SINDyModel`.
        start: the starting model.
        result: the :class:`~sindyjax.RefineResult` of the refinement on the whole flight.
        error_start, error_refined: validation errors (``None`` if every window diverged).
        on: ``"held-out"`` or ``"cross-validation"``.
        window: validation window length in samples.
        folds: number of cross-validation blocks (0 with a held-out flight).
        n_diverged_start, n_diverged_refined: validation windows whose rollout diverged.
        difference, difference_se: mean over validation windows of (refined - start) mean
            squared normalised error, and its standard error: when ``|difference|`` is
            within about two standard errors the data do not resolve the two models (both
            predict to within the measurement noise) and the start is kept.
        free_x0: whether the refinement fitted the window initial states.
    """

    selected: str
    model: SINDyModel
    start: SINDyModel
    result: RefineResult
    error_start: float | None
    error_refined: float | None
    on: str
    window: int
    folds: int
    n_diverged_start: int
    n_diverged_refined: int
    difference: float = 0.0
    difference_se: float = float("inf")
    free_x0: bool = True

    @property
    def status(self) -> Status:
        """The refinement's :class:`~sindyjax.Status` (``result.status``)."""
        return self.result.status

    @property
    def resolved(self) -> bool:
        """Whether the validation data tell the two models apart (``|difference| > 2 se``)."""
        return bool(abs(self.difference) > 2 * self.difference_se)

    @property
    def noise_floor(self) -> float:
        """The refinement's final loss: about the relative state-noise level of the data."""
        return float(self.result.loss)

    def to_dict(self) -> dict:
        """JSON-ready report (nothing NaN or inf): the choice, both models, both errors."""
        res = self.result
        m = np.asarray(res.mask)
        return {
            "selected": self.selected,
            "xi": _json_matrix(self.model.xi),
            "equations": self.model.equations(),
            "refined": {
                "xi": _json_matrix(res.xi),
                "stderr": _json_matrix(res.stderr, keep=m),
                "well_determined": np.asarray(res.well_determined).tolist(),
                "status": res.status_name,
                "iterations": int(res.iterations),
                "loss_start": float(res.loss_start),
                "loss": float(res.loss),
                "n_diverged": int(res.n_diverged),
                "window": res.window,
                "free_x0": bool(self.free_x0),
                "loss_definition": _LOSS_DEFINITION,
            },
            "validation": {
                "traj_error": self.error_start,
                "traj_error_refined": self.error_refined,
                "selected": self.selected,
                "on": self.on,
                "window": self.window,
                "folds": self.folds,
                "n_diverged": self.n_diverged_start,
                "n_diverged_refined": self.n_diverged_refined,
                "noise_floor": self.noise_floor,
                "difference": self.difference,
                "difference_se": _finite(self.difference_se),
                "resolved": self.resolved,
                "definition": _VALIDATION_DEFINITION,
                "rule": _RULE,
            },
        }


def _compare(pairs):
    """Pooled errors of the start and refined models from per-window ``(mse, ok)`` pairs.

    Returns the RMS errors over each model's non-diverged windows, the diverged counts, and
    the paired difference of the mean squared errors with its standard error (over the
    windows where both succeeded), which says whether the data resolve the two models.
    """
    out = {}
    for name in ("start", "refined"):
        mse = np.concatenate([p[name][0] for p in pairs])
        ok = np.concatenate([p[name][1] for p in pairs])
        out[name] = (mse, ok)
    errs = {k: float(np.sqrt(np.mean(m[o]))) if o.any() else None for k, (m, o) in out.items()}
    div = {k: int((~o).sum()) for k, (_, o) in out.items()}
    both = out["start"][1] & out["refined"][1]
    d = out["refined"][0][both] - out["start"][0][both]
    diff = float(d.mean()) if d.size else 0.0
    se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("inf")
    return errs, div, diff, se


def _check_cv(flight, folds, options) -> None:
    """Refuse a cross-validation that cannot run, before the (costly) refinement."""
    if int(folds) != folds or folds < 2:
        raise ValueError(f"folds must be an integer >= 2; got {folds!r}.")
    fit_window = check_window(options.get("window", 200))
    n_w = flight.x.shape[0] // fit_window
    if n_w < 2:
        raise ValueError(
            f"cross-validation needs at least 2 windows of {fit_window} samples; the flight "
            f"has {n_w}: pass validate= (a held-out flight) or a smaller window."
        )


def _cv_pairs(flight, start, mask, library, fit_window, window, folds, options):
    """Per-window errors on each held-out block, the refinement rerun without that block."""
    n_w = flight.x.shape[0] // fit_window
    blocks = np.array_split(np.arange(n_w), min(int(folds), n_w))
    if min(len(b) for b in blocks) * fit_window < window:
        raise ValueError(
            f"validation_window={window} is longer than a cross-validation block "
            f"({min(len(b) for b in blocks) * fit_window} samples): pass fewer folds or a "
            "shorter validation window."
        )
    pairs = []
    for block in blocks:
        weights = np.ones(n_w)
        weights[block] = 0.0
        fold = refine(flight, start, mask, library=library, window_weights=weights, **options)
        a, b = block[0] * fit_window, (block[-1] + 1) * fit_window
        part = Flight(flight.t[a:b], flight.x[a:b], flight.beta[a:b])
        pairs.append({
            "start": window_errors(part, start, library, window),
            "refined": window_errors(part, fold.xi, library, window),
        })  # fmt: skip
    return pairs, len(blocks)


def refine_select(
    flight: Flight,
    xi: Float[ArrayLike, "q n"] | SINDyModel,
    mask: ArrayLike | None = None,
    *,
    library: Library | None = None,
    validate: Flight | None = None,
    folds: int = 4,
    validation_window: int | None = None,
    **options,
) -> RefineSelection:
    """Refine a start and keep the refined model only if it predicts unseen data better.

    Args:
        flight: the training flight.
        xi: the start, coefficients ``(q, n)`` with ``library=`` or a
            :class:`~sindyjax.SINDyModel` (e.g. ``sindyjax.fit``'s result).
        mask: free coefficients (default: the nonzeros of the start).
        library: candidate library (default: the model's; required for a bare array).
        validate: a held-out flight; ``None``: blocked cross-validation on ``flight``.
        folds: cross-validation blocks (without ``validate``; at most the number of windows).
        validation_window: window of the validation error (default: the refinement's).
        **options: passed to :func:`~sindyjax.refine` (``window``, ``free_x0``, ...).

    Returns:
        A :class:`RefineSelection`; ``.model`` is the selected model, ``.to_dict()`` the report.

    Raises:
        ValueError: for what :func:`~sindyjax.refine` rejects, ``folds < 2`` or a training
            flight with fewer than two windows and no ``validate`` flight.
    """
    names = xi.state_names if isinstance(xi, SINDyModel) else ()
    xi_arr, library = resolve_model(xi, library)
    if validate is None:
        _check_cv(flight, folds, options)
    else:
        check_flight(validate, xi_arr.shape[1])
    res = refine(flight, xi_arr, mask, library=library, **options)
    window = res.window if validation_window is None else check_window(validation_window)
    if validate is None:
        pairs, n_folds = _cv_pairs(
            flight, xi_arr, mask, library, res.window, window, folds, options
        )
        on = "cross-validation"
    else:
        pairs = [{
            "start": window_errors(validate, xi_arr, library, window),
            "refined": window_errors(validate, res.xi, library, window),
        }]  # fmt: skip
        on, n_folds = "held-out", 0
    errs, div, diff, diff_se = _compare(pairs)
    start = SINDyModel(xi_arr, library, names)
    e_s = np.inf if errs["start"] is None else errs["start"]
    e_r = np.inf if errs["refined"] is None else errs["refined"]
    diverged = bool(res.status == Status.diverged)
    better = not diverged and div["refined"] <= div["start"] and e_r < e_s
    return RefineSelection(
        selected="refined" if better else "stlsq",
        model=res.model(state_names=names) if better else start,
        start=start,
        result=res,
        error_start=errs["start"],
        error_refined=errs["refined"],
        on=on,
        window=window,
        folds=n_folds,
        n_diverged_start=div["start"],
        n_diverged_refined=div["refined"],
        difference=diff,
        difference_se=diff_se,
        free_x0=bool(options.get("free_x0", True)),
    )


def refine_report(
    flight: Flight,
    xi: Float[ArrayLike, "q n"] | SINDyModel,
    mask: ArrayLike | None = None,
    *,
    validate: Flight | None = None,
    library: Library | None = None,
    validation_window: int | None = None,
    **options,
) -> dict:
    """:func:`refine_select` as a JSON-ready dict (what ``sindyjax fit --refine`` reports).

    Returns:
        ``{"selected", "xi" and "equations" (of the selected model: merged into a ``fit``
        report they replace the start's, which ``sindyjax fit`` keeps under "stlsq"),
        "refined": {"xi", "stderr" (None where not free or singular), "well_determined",
        "status", "iterations", "loss_start", "loss", "n_diverged", "window", "free_x0",
        "loss_definition"}, "validation": {"traj_error" (start), "traj_error_refined",
        "selected", "on" ("held-out" | "cross-validation"), "window", "folds", "n_diverged",
        "n_diverged_refined", "noise_floor", "difference", "difference_se", "resolved",
        "definition", "rule"}}``.
    """
    sel = refine_select(flight, xi, mask, library=library, validate=validate,
                        validation_window=validation_window, **options)  # fmt: skip
    return sel.to_dict()
