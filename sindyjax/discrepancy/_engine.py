"""The generic discrepancy engine: find where a model and data disagree, name what is missing.

Nothing here knows a particular system. :func:`discover` takes data (anything
:func:`sindyjax.fit` accepts), the nominal model's library (and mask), and candidate effects
(:class:`Effect`, pointwise ``terms(x, u)`` in any number of states and inputs); it builds
the regression rows once for the library and every candidate (logged derivatives when given,
else the held-input integral rows), and runs the one selection engine (:mod:`._select`):
per-equation whiteness tests, forward group selection with statistical (HAC Wald, Schwarz
evidence), practical (blocked cross-validation) and physical (plausible readings) rules, and
the equations left unexplained. :func:`find_and_name` runs the same engine on rows a user
built. A system can bring its own rows and catalogue (the quadcopter does:
:func:`sindyjax.quadcopter.discovery.discover`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np
from jaxtyping import Float

from ..data import Flight, RegressionRows, as_flights, regression_rows, resolve_method
from ..identification import Library
from ..model import SINDyModel
from ..model._gap import default_horizon, pooled_gap, window_samples
from ._effect import Effect, call_interpret, call_terms, implausible_with, reading_order
from ._evidence import EffectEvidence, RowsDiscovery, _num
from ._nuisance import slow_equations
from ._processing import (
    centred_mean,
    derivative_artefacts,
    interpolation_knots,
    interval_means,
    settled_smoothing,
)
from ._rows import GivenRows
from ._select import Group, Rules, find, forward_select
from ._signals import ComputedRows, aux_signals, effect_features, segment_signals
from ._stats import hac_covariance, lstsq_fit

__all__ = ["Discovery", "discover", "find_and_name", "unexplained_equations"]


def unexplained_equations(sel, n: int) -> list[int]:
    """Equations (1-based) still flagged after naming, or whose held-out residual holds
    structure."""
    return sorted({j + 1 for j in range(n) if sel.find_after[j]["flagged"]} | set(sel.structured))


def _candidate_blocks(candidates: dict, rows: int, n: int):
    blocks, groups = {}, []
    for name, (cols, eqs) in candidates.items():
        cols = np.asarray(cols, float)
        cols = cols[:, None] if cols.ndim == 1 else cols
        eqs = [(q,) if np.isscalar(q) else tuple(q) for q in eqs]
        if cols.shape[0] != rows or cols.ndim != 2 or cols.shape[1] != len(eqs):
            raise ValueError(
                f"candidate {name!r}: columns must be (r, k) with one equation list per column; "
                f"got {cols.shape} and {len(eqs)} lists."
            )
        if any(e < 1 or e > n for q in eqs for e in q):
            raise ValueError(f"candidate {name!r}: equations must lie in 1..{n}.")
        if not np.all(np.isfinite(cols)):
            raise ValueError(f"candidate {name!r} contains NaN or inf.")
        blocks[name] = (cols, eqs)
        groups.append(Group(name, tuple(sorted({e for q in eqs for e in q}))))
    return blocks, groups


def _check_rows(theta, target, mask):
    if theta.ndim != 2 or target.ndim != 2 or theta.shape[0] != target.shape[0]:
        raise ValueError(
            f"theta (r, q) and target (r, n) must share their rows; got {theta.shape} and "
            f"{target.shape}."
        )
    if mask.shape != (theta.shape[1], target.shape[1]):
        raise ValueError(
            f"mask must be (q, n) = {(theta.shape[1], target.shape[1])}; got {mask.shape}."
        )
    if theta.shape[0] < 100:
        raise ValueError(f"at least 100 rows are needed; got {theta.shape[0]}.")
    for a, what in ((theta, "theta"), (target, "target")):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what} contains NaN or inf.")


def _rows_coefficients(prob, ev, spec):
    coefs = {}
    for j in ev.equations:
        a, labels = prob.design(j - 1, spec)
        c, r, _ = lstsq_fit(a, prob.b[:, j - 1])
        se = np.sqrt(np.clip(np.diag(hac_covariance(a, r)), 0, None))
        for k, lab in enumerate(labels):
            if lab[0] == ev.name:
                coefs[f"{ev.name}[{lab[1]}] (eq {j})"] = (float(c[k]), float(se[k]))
    return dataclasses.replace(ev, coefficients=coefs)


def _confirm_rows(confirm, mask, blocks, cv_block):
    """The integral rows that confirm a given-rows discrepancy (see :func:`find_and_name`)."""
    if not (isinstance(confirm, tuple) and len(confirm) == 3):
        raise ValueError("confirm must be a tuple (theta_c, target_c, candidates_c).")
    theta_c, target_c = np.asarray(confirm[0], float), np.asarray(confirm[1], float)
    _check_rows(theta_c, target_c, mask)
    blocks_c, _ = _candidate_blocks(confirm[2], theta_c.shape[0], target_c.shape[1])
    if set(blocks_c) != set(blocks):
        raise ValueError(
            f"confirm's candidates must have the same names as candidates: {sorted(blocks)}; "
            f"got {sorted(blocks_c)}."
        )
    rows = GivenRows(theta_c, target_c, mask, blocks_c, cv_block)
    rows.mode = "integral"
    return rows


def find_and_name(
    theta: np.ndarray,
    target: np.ndarray,
    mask: np.ndarray,
    candidates: dict,
    *,
    alpha: float = 1e-4,
    alpha_find: float = 1e-3,
    min_explained: float = 0.25,
    min_gain: float = 0.03,
    min_share: float = 0.1,
    min_explainable: float = 0.5,
    min_size: float = 0.01,
    resolution: float = 1e-4,
    cv_block: int = 20,
    max_effects: int = 4,
    confirm: tuple | None = None,
    confirm_resolution: float = 1e-3,
) -> RowsDiscovery:
    """The Find and Name steps of :func:`discover` on arbitrary regression rows.

    For data that are not a whole 12-state quadcopter flight (e.g. the Crazyflie log's three
    angular-rate equations): the nominal model is least squares of ``target`` on ``theta``
    within ``mask``; each candidate group is tested by the same engine as :func:`discover`
    (HAC Wald, Schwarz evidence, held-out gain, share of the excess explained, share of the
    held-out improvement) and forward-selected. Candidates have no physical reading here, so
    no plausibility check: interpret the named coefficients yourself. Rows should be in time
    order (the whiteness test and the CV blocks rely on it). When the targets are
    differentiated signals, pass ``confirm``: the same equations' held-input integral rows
    built from the logged states (``sj.data.integral_regression``); as in :func:`discover`,
    an equation then counts as disagreeing only if those rows flag it too (MA(1)-robust
    structure test), so a differentiator's coloured error is not a discrepancy. Without it,
    such an error can be flagged here.

    Args:
        theta: nominal candidate columns ``(r, q)``.
        target: regression targets ``(r, n)``.
        mask: ``(q, n)`` nominal structure.
        candidates: ``{name: (columns (r, k), [1-based equations of each column])}``.
        alpha, alpha_find, min_explained, min_gain, min_share, min_explainable, min_size,
            resolution, max_effects: as in :func:`discover`.
        cv_block: rows per cross-validation block.
        confirm: optional ``(theta_c, target_c, candidates_c)``: integral rows of the same
            equations (same ``mask`` and candidate names, any row count >= 100).
        confirm_resolution: ``resolution`` of the confirmation rows (their quadrature error).

    Returns:
        A :class:`RowsDiscovery`.

    Raises:
        ValueError: for inconsistent shapes or non-finite values.
    """
    theta, target = np.asarray(theta, float), np.asarray(target, float)
    mask = np.asarray(mask, bool)
    _check_rows(theta, target, mask)
    rules = Rules(
        alpha=alpha,
        alpha_find=alpha_find,
        min_explained=min_explained,
        min_gain=min_gain,
        min_share=min_share,
        resolution=resolution,
        max_effects=max_effects,
        min_explainable=min_explainable,
        min_size=min_size,
        confirm_resolution=confirm_resolution,
    )
    blocks, groups = _candidate_blocks(candidates, theta.shape[0], target.shape[1])
    prob = GivenRows(theta, target, mask, blocks, cv_block)
    if confirm is not None:
        prob.confirm = _confirm_rows(confirm, mask, blocks, cv_block)
        prob, rules, _ = _states_decide(prob, rules)
    sel = forward_select(prob, groups, rules)
    named = tuple(_rows_coefficients(prob, ev, sel.spec) for ev in sel.named)
    sd = np.std(target, axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    n = target.shape[1]
    return RowsDiscovery(
        equations=[j + 1 for j in range(n) if sel.find_before[j]["flagged"]],
        named=named,
        tested=tuple(next((x for x in named if x.name == t.name), t) for t in sel.tested),
        unexplained=unexplained_equations(sel, n),
        find_before=sel.find_before,
        find_after=sel.find_after,
        residual_before=np.sqrt(np.mean(sel.resid_before**2, axis=0)) / sd,
        residual_after=np.sqrt(np.mean(sel.resid_after**2, axis=0)) / sd,
        rejected=sel.rejected,
    )


# --------------------------------------------------------------------------------------------
# discover for any system: data, the nominal library (and mask), candidate effects
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Discovery:
    """What :func:`discover` found, named, rejected and left unexplained, for any system.

    Attributes:
        equations: 1-based equations whose nominal residual disagrees with the data.
        effects: the named effects (:class:`EffectEvidence`, ``.name``, coefficients with
            HAC standard errors, physical readings).
        rejected: candidates that passed the statistics but not a physical or share rule,
            with the reason.
        tested: every candidate's evidence at its last test.
        unexplained: equations still disagreeing after the named effects are added (or
            whose held-out residual still holds structure).
        find_before, find_after: per-equation whiteness statistics before and after.
        residual_before, residual_after: per-equation RMS residual / RMS of the target.
        validation: on held-out data, ``{"residual_before": [...], "residual_after": [...]}``
            per equation (models fitted on the training data), or ``None``.
        nominal_model, model: the nominal model and the model with the named effects, as
            :class:`~sindyjax.SINDyModel` on the library plus every candidate's terms.
        method: how the regression rows were formed (``"given"`` or ``"integral"``).
        notes: plain-language notes (e.g. disagreement only on logged derivatives).
        processing: what the data's processing was found to be (``{"kind": "derivative
            processing" | "non-causal smoothing", "evidence", "action", ...}``).
        gap: the short-horizon simulation gap of the nominal model and the model with the
            named effects on the data (:func:`sindyjax.model.pooled_gap`: windows of
            ``"horizon"`` s from the logged state under the logged held inputs, each state's
            RMS error over its standard deviation, 1.0 = as large as the signal): ``{"horizon",
            "before", "after", "per_state_before", "per_state_after", "states"}`` (1-based
            states averaged), or ``None`` when no segment is one window long. With
            ``validate``, ``validation`` holds the same on the held-out data.
        not_testable: ``{"name", "reason"}`` of candidates whose ``applicable`` ruled out
            every segment.
        settings: ``{name: setting}`` of the named effects with a setting (e.g. a time
            constant), as the model uses them.

    The models' inputs are the data's inputs followed by each aux effect's signals at its
    setting (:meth:`model_inputs`); without aux effects they are the data's inputs.
    """

    equations: list[int]
    effects: tuple[EffectEvidence, ...]
    rejected: tuple[EffectEvidence, ...]
    tested: tuple[EffectEvidence, ...]
    unexplained: list[int]
    find_before: tuple[dict, ...]
    find_after: tuple[dict, ...]
    residual_before: np.ndarray
    residual_after: np.ndarray
    validation: dict | None
    nominal_model: SINDyModel
    model: SINDyModel
    method: str
    notes: tuple[str, ...] = ()
    processing: tuple[dict, ...] = ()
    gap: dict | None = None
    not_testable: tuple[dict, ...] = ()
    settings: dict = dataclasses.field(default_factory=dict)
    _inputs: object = dataclasses.field(default=None, repr=False)

    def model_inputs(
        self,
        x: Float[np.ndarray, "m n"],
        t: Float[np.ndarray, " m"],
        u: Float[np.ndarray, "m p"],
    ) -> Float[np.ndarray, "m p_model"]:
        """The inputs ``model`` and ``nominal_model`` take on data ``(x, t, u)``: ``u``, then
        each aux effect's signals at its setting, held over each sample interval as a
        simulation holds them (``model.simulate``). Without aux effects, ``u`` itself."""
        flight = as_flights(x, t=t, u=u)[0]
        if self._inputs is None:
            return np.asarray(flight.beta, float)
        return self._inputs(flight)

    @property
    def named(self) -> list[str]:
        """Names of the named effects."""
        return [e.name for e in self.effects]

    @property
    def discrepancy(self) -> bool:
        """Whether any equation disagrees with the nominal model."""
        return bool(self.equations)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        val = None
        if self.validation is not None:
            val = {k: _gap_json(v) if k == "gap" else [_num(x) for x in v]
                   for k, v in self.validation.items()}  # fmt: skip
        return {
            "discrepancy": self.discrepancy,
            "equations": list(self.equations),
            "effects": [e.to_dict() for e in self.effects],
            "rejected": [e.to_dict() for e in self.rejected],
            "unexplained": list(self.unexplained),
            "residual_before": [_num(v) for v in self.residual_before],
            "residual_after": [_num(v) for v in self.residual_after],
            "validation": val,
            "method": self.method,
            "notes": list(self.notes),
            "processing": [dict(p) for p in self.processing],
            "not_testable": [dict(d) for d in self.not_testable],
            "settings": {k: _num(v) for k, v in self.settings.items()},
            "gap": _gap_json(self.gap),
            "gap_metric": (
                "RMS over windows, samples and states of the short-horizon open-loop "
                "simulation error (windows of gap.horizon s from the logged state, logged "
                "inputs held), each state divided by its standard deviation over the data: "
                "1.0 = as large as the signal"
            ),
        }

    def summary(self) -> str:
        """The report as text: disagreeing equations, named effects with readings, the rest."""
        names = self.model.state_names
        lines = [
            f"Processing: {p['kind']} ({p['evidence']}); {p['action']}." for p in self.processing
        ]
        if not self.equations:
            lines.append("No discrepancy: every equation's residual is white at the rules' level.")
        else:
            eqs = ", ".join(f"{j} ({names[j - 1]}')" for j in self.equations)
            lines.append(f"Discrepancy in equation(s) {eqs} (rows: {self.method}).")
        for e in self.effects:
            lines.append(
                f"Named: {e.name} in eqs {list(e.equations)}  (evidence {e.evidence:.4g}, "
                f"p = {e.p_value:.2g}, CV gain {100 * e.cv_gain:.1f}%, "
                f"{100 * e.explainable_gain:.0f}% of the explainable)"
            )
            lines += e.together_lines()
            for k, (v, s) in e.coefficients.items():
                lines.append(f"    {k}: {v:.4g} +- {s:.2g}")
            lines += e.reading_lines()
            if e.caveat:
                lines.append(f"    caveat: {e.caveat}")
        for e in self.rejected:
            lines.append(f"Rejected: {e.name} ({e.reason})")
        for d in self.not_testable:
            lines.append(f"Not testable: {d['name']} ({d['reason']}).")
        if self.unexplained:
            lines.append(f"Unexplained: eqs {self.unexplained}.")
        elif self.equations:
            lines.append("Unexplained: none (every disagreeing equation is explained).")
        for label, g in (("data", self.gap), ("held out", (self.validation or {}).get("gap"))):
            if g is not None:
                lines.append(
                    f"Simulation gap ({label}, {g['horizon']:.3g} s windows): "
                    f"{g['before']:.4g} -> {g['after']:.4g} of the states' spread"
                )
        if self.validation is not None:
            before = np.asarray(self.validation["residual_before"])
            after = np.asarray(self.validation["residual_after"])
            eqs = sorted({q for e in self.effects for q in e.equations}) or self.equations
            for j in eqs:
                lines.append(
                    f"Held out, eq {j}: residual {before[j - 1]:.4g} -> {after[j - 1]:.4g} "
                    "of the target's RMS"
                )
        lines += [f"Note: {n}" for n in self.notes]
        return "\n".join(lines)


def _gap_json(g: dict | None) -> dict | None:
    if g is None:
        return None

    def num(v):
        return v if isinstance(v, int) else _num(v)

    return {k: [num(x) for x in v] if isinstance(v, list) else num(v) for k, v in g.items()}


def _states_decide(prob, rules):
    """Rows with integral confirmation: where the logged derivatives disagree with the
    nominal model and the states do not, select on the integral rows (see
    :mod:`._processing`). Returns ``(rows, rules, processing entries)``."""
    confirm = getattr(prob, "confirm", None)
    if confirm is None:
        return prob, rules, []
    artefacts = derivative_artefacts(find(prob, {}, rules)[0])
    if not artefacts:
        return prob, rules, []
    entry = {
        "kind": "derivative processing",
        "equations": artefacts,
        "evidence": f"eqs {artefacts} disagree with the nominal model on the logged "
        "derivatives but not on the held-input integral rows built from the states",
        "action": "the states decide: effects are selected and read on the integral rows",
    }
    return confirm, dataclasses.replace(rules, resolution=rules.confirm_resolution), [entry]


def _smoothing_entry(window: int, gain: float) -> dict:
    return {
        "kind": "non-causal smoothing",
        "window": int(window),
        "evidence": f"a centred moving mean over {window} samples of the inputs raises the "
        f"rows' log-likelihood by {gain:.4g} (a causal system cannot respond before its inputs "
        "step: the states were smoothed)",
        "action": "the same smoother is applied to the inputs of every column",
    }


def _original_clocks(segs):
    """Segments whose states were linearly interpolated onto a faster clock, put back on
    their original samples (inputs averaged over each interval), and the processing entry."""
    out, hit = [], []
    for f in segs:
        knots = interpolation_knots(np.asarray(f.x))
        if knots is None:
            out.append(f)
            continue
        dx = None if f.dx is None else jnp.asarray(np.asarray(f.dx)[knots])
        beta = jnp.asarray(interval_means(np.asarray(f.beta), knots), f.x.dtype)
        out.append(Flight(jnp.asarray(f.t)[knots], jnp.asarray(f.x)[knots], beta, None, dx))
        hit.append(1 - knots.size / f.t.shape[0])
    if not hit:
        return segs, []
    entry = {
        "kind": "interpolated states",
        "evidence": f"in {len(hit)} segment(s) {100 * max(hit):.0f}% of the samples lie exactly "
        "on the line through their neighbours (states interpolated onto a faster clock)",
        "action": "rows on the original samples, inputs averaged over each interval",
    }
    return out, [entry]


def _rows_of(segs, joint, method: str, families=()):
    """Regression rows of every segment, and ``(window, gain)`` of the centred smoothing the
    states were found to have seen (integral rows; the inputs then get the same smoother and
    each segment loses ``window // 2`` rows at either end). ``families``: the effects with a
    setting, ``(grid, columns(setting))``, that settle a smoothing found
    (:func:`settled_smoothing`)."""
    if method == "given":
        return regression_rows(segs, joint, "given"), (1, 0.0)
    rows = regression_rows(segs, joint, "integral", form="difference")
    a, b = np.asarray(rows.a, float), np.asarray(rows.b, float)
    finite = np.all(np.isfinite(a), axis=0)
    window, gain = settled_smoothing(a[:, finite], b, families) if finite.any() else (1, 0.0)
    if window == 1:
        return rows, (1, 0.0)
    return _rows_at(segs, joint, window), (window, gain)


def _rows_at(segs, joint, window: int):
    """Integral rows of every segment with the inputs through the centred smoother of
    ``window`` samples that the states saw (``window // 2`` rows lost at either end)."""
    if window == 1:
        return regression_rows(segs, joint, "integral", form="difference")
    h = window // 2
    parts_a, parts_b = [], []
    for f in segs:
        u = jnp.asarray(centred_mean(np.asarray(f.beta, float), window), f.x.dtype)
        r = regression_rows([Flight(f.t, f.x, u)], joint, "integral", form="difference")
        parts_a.append(np.asarray(r.a)[h : r.a.shape[0] - h])
        parts_b.append(np.asarray(r.b)[h : r.b.shape[0] - h])
    return RegressionRows(
        jnp.asarray(np.concatenate(parts_a)), jnp.asarray(np.concatenate(parts_b)), "integral"
    )


def _check_disturbance(disturbance, hz, n: int) -> tuple[int, ...]:
    eqs = tuple(int(j) for j in disturbance)
    bad = [j for j in eqs if not 1 <= j <= n]
    if bad:
        raise ValueError(
            f"disturbance names equations {bad}; the data have equations 1..{n} (1-based)."
        )
    if eqs and not (np.isfinite(hz) and hz > 0):
        raise ValueError(f"disturbance_hz must be a positive frequency in Hz; got {hz!r}.")
    return eqs


def _check_effects(effects, n: int) -> tuple[Effect, ...]:
    if isinstance(effects, Effect):
        effects = (effects,)
    effects = tuple(effects)
    if not effects:
        raise ValueError("effects: give at least one candidate Effect to test.")
    for e in effects:
        if not isinstance(e, Effect):
            raise ValueError(
                f"effects must be sindyjax.discrepancy.Effect objects; got {type(e).__name__}."
            )
        if e.aux is None and len(e.settings) > 1:
            raise ValueError(
                f"effect {e.name!r} has a setting search but no aux: the setting reaches the "
                "columns only through aux(signals, setting) (and terms(x, u, aux)); give it "
                "an aux, or drop the settings for pointwise terms(x, u)."
            )
        if e.aux is not None and e.n_aux < 1:
            raise ValueError(f"effect {e.name!r} has an aux function but n_aux = {e.n_aux}.")
        if e.needs_rotor_speeds:
            raise ValueError(
                f"effect {e.name!r} needs logged rotor speeds (a quadcopter effect): test it "
                "with the quadcopter's sj.discover(flight)."
            )
        if max(e.effect_equations) > n:
            raise ValueError(
                f"effect {e.name!r} enters equation {max(e.effect_equations)} but the data "
                f"have {n} states (equations are 1-based, 1..{n})."
            )
    names = [e.name for e in effects]
    if len(set(names)) != len(names):
        raise ValueError(f"effects contains a name twice: {names}.")
    return effects


def _joint_library(library: Library, effects, x0, u0) -> tuple[Library, list[int]]:
    """The library's candidates followed by every effect's terms, as one library.

    Its inputs are ``z = [u, aux of each aux effect in order]`` (just ``u`` when no effect
    has an aux): the model :func:`discover` returns takes them (``Discovery.model_inputs``).
    """
    sizes = []
    for e in effects:
        aux0 = None if e.aux is None else jnp.zeros(e.n_aux, x0.dtype)
        try:
            v = jnp.asarray(call_terms(e, x0, u0, aux0))
        except (IndexError, TypeError) as err:
            form = "terms(x, u)" if e.aux is None else f"terms(x, u, aux of {e.n_aux})"
            raise ValueError(
                f"effect {e.name!r}: {form} failed on one sample of the data "
                f"(x of shape {x0.shape}, u of shape {u0.shape}): {err}"
            ) from err
        if v.shape != (len(e.term_names),):
            raise ValueError(
                f"effect {e.name!r}: terms must return {len(e.term_names)} values per sample "
                f"(one per term name); got shape {v.shape}."
            )
        sizes.append(len(e.term_names))

    names = tuple(library.names) + tuple(f"{t} [{e.name}]" for e in effects for t in e.term_names)
    p = int(u0.shape[0])
    fn = _joint_fn(library.fn, tuple(effects), p)
    n_aux = sum(e.n_aux for e in effects if e.aux is not None)
    return Library(fn, names, library.n_states, p + n_aux), sizes


@functools.lru_cache(maxsize=16)
def _joint_fn(library_fn, effects: tuple, p: int):
    """The library's features then every effect's terms, pointwise in ``(x, z)`` with
    ``z = [u (p), aux of each aux effect]``; one function per library, effects and ``p``, so
    that the programs built on it are traced once per process."""

    def fn(x, z):
        u, off = z[:p], p
        parts = [library_fn(x, u)]
        for e in effects:
            aux = None
            if e.aux is not None:
                aux, off = z[off : off + e.n_aux], off + e.n_aux
            parts.append(jnp.asarray(call_terms(e, x, u, aux), x.dtype).reshape(-1))
        return jnp.concatenate(parts)

    return fn


@functools.lru_cache(maxsize=16)
def _aux_library(effect: Effect, n: int, p: int) -> Library:
    """The columns of one aux effect as a library in ``(x, [u, aux])``."""
    return Library(effect_features(effect, p), tuple(effect.term_names), n, p + effect.n_aux)


def _with_aux(segs, sigs, effects, settings, dx=True):
    """The segments with their inputs extended by each aux effect's signals at its setting
    (``settings[name]``), in the order of ``effects``."""
    out = []
    for f, sig in zip(segs, sigs, strict=True):
        parts = [np.asarray(f.beta, float)]
        parts += [aux_signals(e, sig, settings[e.name]) for e in effects if e.aux is not None]
        z = jnp.asarray(np.concatenate(parts, axis=1), f.x.dtype)
        out.append(Flight(f.t, f.x, z, None, f.dx if dx else None))
    return out


def _aux_columns(effect: Effect, segs, method: str, window: int):
    """``columns(setting) -> (r, k)``: the effect's regression rows at a setting, in the
    same form, smoother and trimming as the other columns of ``segs``' rows."""
    lib = _aux_library(effect, int(segs[0].x.shape[1]), int(segs[0].beta.shape[1]))
    sigs = [segment_signals(f, interval_average=method != "given") for f in segs]

    def columns(setting):
        zsegs = _with_aux(segs, sigs, (effect,), {effect.name: setting})
        if method == "given":
            rows = regression_rows(zsegs, lib, "given")
        else:
            rows = _rows_at(zsegs, lib, window)
        a = np.asarray(rows.a, float)
        if not np.all(np.isfinite(a)):
            raise ValueError(
                f"effect {effect.name!r}: its columns at setting {setting!r} contain NaN or "
                "inf; check its terms and aux on the data's range."
            )
        return a

    return columns


def _problem(segs, library, effects, mask, cv_block, method: str):
    """The rows of ``segs`` (the library, pointwise effects' blocks, aux effects' columns
    on demand) and the smoothing ``(window, gain)`` found."""
    point = tuple(e for e in effects if e.aux is None)
    joint, sizes = _joint_library(library, point, segs[0].x[0], segs[0].beta[0])
    families = [
        (e.settings, _aux_columns(e, segs, method, 1)) for e in effects if e.aux is not None
    ]
    rows, smoothing = _rows_of(segs, joint, method, families)
    mode = "derivatives" if method == "given" else "integral"
    computed = {
        e.name: (_aux_columns(e, segs, method, smoothing[0]), [tuple(q) for q in e.equations])
        for e in effects
        if e.aux is not None
    }
    prob = _given_rows(rows, library.n_features, point, sizes, mask, cv_block, mode)
    prob = ComputedRows(
        prob.paper,
        prob.b,
        mask,
        prob.blocks,
        cv_block,
        computed,
        {e.name: e.settings[0] for e in effects},
        [e.name for e in effects],
    )
    prob.mode = mode
    prob.t_rows, prob.segments = _row_times(segs, method, smoothing[0])
    return prob, smoothing


#: The simulation gap's windows, in sample intervals, when ``discover`` is not given a horizon.
GAP_SAMPLES = 50


def _excited(x: np.ndarray) -> list[int]:
    """0-based states that move beyond round-off over the data."""
    x = np.asarray(x, float)
    spread = np.std(x, axis=0)
    return [j for j in range(x.shape[1]) if spread[j] > 1e-9 * max(1.0, np.abs(x[:, j]).max())]


def _gap(segs, joint, effects, settings, xis, horizon):
    """``{"horizon", "before", "after", "per_state_before", "per_state_after", "states"}``
    of the nominal and augmented coefficient sets ``xis`` on the segments ``segs`` (see
    :func:`sindyjax.model.pooled_gap`; aux effects' signals at ``settings``), or ``None``
    when no segment holds a window."""
    if horizon is None:
        horizon = default_horizon(segs[0].t, GAP_SAMPLES)
    x_all = np.concatenate([np.asarray(f.x, float) for f in segs])
    states = _excited(x_all) or list(range(x_all.shape[1]))
    pieces = [(f.x, _model_inputs(effects, settings, f), f.t, 0) for f in segs]
    if not any(np.asarray(f.t).shape[0] >= window_samples(f.t, horizon) for f in segs):
        return None  # no segment is one window long
    gaps, per_state, *_ = pooled_gap(joint.fn, xis, pieces, horizon, states=states)
    return {
        "horizon": float(horizon),
        "before": float(gaps[0]),
        "after": float(gaps[1]),
        "per_state_before": [float(v) for v in per_state[0]],
        "per_state_after": [float(v) for v in per_state[1]],
        "states": [j + 1 for j in states],
    }


def _row_times(segs, method: str, window: int):
    """The rows' times and each segment's row count (:func:`_rows_of`'s rows): every sample
    of a segment for logged derivatives; each interval's start for integral rows, less the
    ``window // 2`` rows a centred smoother takes at either end."""
    h = window // 2
    times = []
    for f in segs:
        t = np.asarray(f.t, float)
        times.append(t if method == "given" else t[:-1][h : t.shape[0] - 1 - h])
    return np.concatenate(times), [t.shape[0] for t in times]


def _given_rows(rows: RegressionRows, q: int, effects, sizes, mask, cv_block, mode):
    a, b = np.asarray(rows.a, float), np.asarray(rows.b, float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=0))
        which = ", ".join(str(i) for i in bad[:5])
        raise ValueError(
            f"the regression rows contain NaN or inf (columns {which}): check the data and "
            "the library and effect terms on its range (log of a negative, division by 0)."
        )
    blocks, off = {}, q
    for e, k in zip(effects, sizes, strict=True):
        blocks[e.name] = (a[:, off : off + k], [tuple(eq) for eq in e.equations])
        off += k
    prob = GivenRows(a[:, :q], b, mask, blocks, cv_block)
    prob.mode = mode
    return prob


def _fit_all(prob, spec, effects, q):
    """Least squares of every equation on its mask plus the candidates in ``spec``, with
    HAC standard errors, as full ``(q + K, n)`` matrices (zeros elsewhere)."""
    k_all = sum(len(e.term_names) for e in effects)
    xi = np.zeros((q + k_all, prob.n_eq))
    se = np.zeros_like(xi)
    offs, off = {}, q
    for e in effects:
        offs[e.name] = off
        off += len(e.term_names)
    for j in range(prob.n_eq):
        a, labels = prob.design(j, spec)
        if a.shape[1] == 0:
            continue
        c, r, _ = lstsq_fit(a, prob.b[:, j])
        s = np.sqrt(np.clip(np.diag(hac_covariance(a, r)), 0, None))
        for k, (who, i) in enumerate(labels):
            row = i if who == "paper" else offs[who] + i
            xi[row, j], se[row, j] = c[k], s[k]
    return xi, se, offs


def _coefs(effect, off, xi, se) -> dict:
    out = {}
    for i, (tn, q) in enumerate(zip(effect.term_names, effect.equations, strict=True)):
        for eq in q:
            out[(tn, eq)] = (float(xi[off + i, eq - 1]), float(se[off + i, eq - 1]))
    return out


def _reading_of(effect, coefs, setting, others=None) -> dict:
    if effect.interpret is None:
        return {}
    return dict(call_interpret(effect, coefs, setting, others=others))


def _readings(effects, spec, offs, xi, se) -> dict:
    """Readings of the effects in the model ``spec`` (``{name: setting}``) in the fit
    ``(xi, se)``, each after those it uses; ``interpret(coefs)`` or, for an effect with a
    setting, ``interpret(coefs, setting)``."""
    out = {}
    for e in reading_order([e for e in effects if e.name in spec]):
        out[e.name] = _reading_of(e, _coefs(e, offs[e.name], xi, se), spec[e.name], out)
    return out


def _model_inputs(effects, settings, flight) -> np.ndarray:
    """The inputs ``z = [u, aux of each aux effect at its setting]`` of the joint library on
    one segment, the aux signals as the simulation holds them (interval means)."""
    sig = segment_signals(flight, interval_average=True, for_simulation=True)
    parts = [sig.u] + [aux_signals(e, sig, settings[e.name]) for e in effects if e.aux]
    return np.concatenate(parts, axis=1)


def _norm_residual(prob, xi, q, effects, spec):
    cols = [prob.paper] + [prob.columns_of(e.name, spec) for e in effects]
    keep = np.ones(xi.shape[0], bool)
    off = q
    for e in effects:
        k = len(e.term_names)
        keep[off : off + k] = e.name in spec
        off += k
    r = prob.b - np.concatenate(cols, axis=1)[:, keep] @ xi[keep]
    sd = np.sqrt(np.mean((prob.b - prob.b.mean(axis=0)) ** 2, axis=0))
    return np.sqrt(np.mean(r**2, axis=0)) / np.where(sd > 0, sd, 1.0)


def _notes(sel, slow=None) -> tuple[str, ...]:
    notes = []
    unconfirmed = [
        j + 1
        for j, w in enumerate(sel.find_before)
        if w.get("derivative_flagged") and not w["flagged"]
    ]
    if unconfirmed:
        notes.append(
            f"eqs {unconfirmed} disagree on the logged derivatives but not on the held-input "
            "integral rows built from the states: an artefact of how the derivatives were "
            "computed, not counted as a discrepancy."
        )
    if slow:
        eqs = sorted(slow["shares"])
        shares = ", ".join(f"eq {j}: {100 * slow['shares'][j]:.0f}%" for j in eqs)
        notes.append(
            f"eqs {eqs} keep a slowly varying disturbance that no candidate describes ({shares} "
            f"of the residual's energy above its noise floor at or below {2 * slow['hz']:g} Hz "
            "after the effects named first). It stays unexplained; the effects were selected "
            "and read again with a "
            f"smooth disturbance up to {slow['hz']:g} Hz ({slow['functions']} functions) "
            "partialled out of every equation as a nuisance, so that it neither hides them nor "
            "is read into them."
        )
    return tuple(notes)


def discover(
    data,
    library: Library,
    effects: Sequence[Effect] | Effect,
    *,
    mask=None,
    validate=None,
    t=None,
    u=None,
    x_dot=None,
    state_names: Sequence[str] | None = None,
    alpha: float = 1e-4,
    alpha_find: float = 1e-3,
    min_explained: float = 0.25,
    min_gain: float = 0.03,
    min_share: float = 0.1,
    min_explainable: float = 0.5,
    min_size: float = 0.01,
    resolution: float | None = None,
    cv_block: int = 20,
    max_effects: int = 4,
    pairs: bool = True,
    disturbance: Sequence[int] = (),
    disturbance_hz: float = 1.0,
    gap_horizon: float | None = None,
) -> Discovery:
    """Find where a nominal model and data disagree and name the missing effects, any system.

    The nominal model is the ``library`` within ``mask`` (every candidate in every equation
    when ``mask`` is ``None``), refitted by least squares so that wrong nominal constants are
    absorbed and not mistaken for a missing effect. The rows are the logged derivatives when
    the data carry them (``x_dot=`` or a flight's ``dx``), confirmed on the held-input
    integral rows built from the states (an equation disagrees only if both say so); else
    the held-input integral rows ``x[k+1] - x[k]`` (inputs held between samples). Each
    candidate effect is then tested by the rules of :mod:`sindyjax.discrepancy._select`
    (HAC Wald, Schwarz evidence, held-out gain and share of the explainable discrepancy,
    share of the improvement; an implausible reading rejects it) and forward-selected.

    Args:
        data: anything :func:`sindyjax.fit` accepts as data: states ``x (m, n)`` with
            ``t=``, ``u=`` (held inputs) and optional ``x_dot=``; a :class:`~sindyjax.Flight`,
            a list of flights or a :class:`~sindyjax.FlightSet`.
        library: the nominal model's candidate functions (:class:`~sindyjax.Library`).
        effects: the candidate effects (:class:`Effect`), ``terms(x, u)`` pointwise.
        mask: ``(q, n)`` boolean structure of the nominal model, or ``None`` (all terms).
        validate: optional held-out data of the same system (same forms as ``data``; arrays
            as a tuple ``(x, t, u)`` or ``(x, t, u, x_dot)``).
        t, u, x_dot: with array ``data``, as in :func:`sindyjax.fit`.
        state_names: names of the states for the report and the model.
        alpha, alpha_find, min_explained, min_gain, min_share, min_explainable, min_size,
            max_effects: the naming rules (as :func:`sindyjax.quadcopter.discovery.discover`).
        resolution: residuals below this fraction of the target's RMS are not a discrepancy;
            default 1e-4 for derivative rows, 1e-3 for integral rows (their quadrature error).
        cv_block: rows per cross-validation block.
        pairs: when no single candidate passes, try pairs sharing an equation (effects that
            only explain together), at the family-wise level ``alpha / pairs searched``.
        disturbance: 1-based equations where a slowly varying disturbance of unknown shape
            may act (a gust on a drag, a drifting load, an unlogged slow input). Where one of
            them stays unexplained after the selection with at least half of its residual's
            energy above the noise floor at or below ``2 disturbance_hz``, zero-mean cosines up to
            ``disturbance_hz`` (each segment's own) are partialled out of every row and the
            selection runs again (:mod:`sindyjax.discrepancy._nuisance`); those equations
            stay ``unexplained``, with a note. An effect is then read from its columns'
            content above that band.
        disturbance_hz: the disturbance's band (Hz): pick it below the dynamics an effect
            is read from.
        gap_horizon: the simulation gap's window (s) (``Discovery.gap``); default 50 sample
            intervals. The gap is reported, never used to name: a model with the named
            effects that simulates worse than the nominal one says so in ``notes``.

    Returns:
        A :class:`Discovery` (``.effects``, ``.rejected``, ``.unexplained``, ``.summary()``).

    Raises:
        ValueError: for data :func:`sindyjax.fit` would refuse, fewer than 100 rows, an
            effect entering an equation the data do not have, terms of the wrong size, or
            non-finite rows.

    Example:
        >>> report = sj.discrepancy.discover(x, library, [friction], t=t, u=force)
        >>> report.named
        ['coulomb_friction']
    """
    segs = as_flights(data, t=t, u=u, x_dot=x_dot)
    if any(f.beta is None for f in segs):
        raise ValueError(
            "the data carry no inputs array (a motor-level quadcopter log?): pass u= or a "
            "Flight with inputs; for a quadcopter motor log use sj.discover(flight)."
        )
    segs, resampled = _original_clocks(segs)
    n = segs[0].x.shape[1]
    if not isinstance(library, Library):
        raise ValueError(f"library must be a sindyjax.Library; got {type(library).__name__}.")
    effects = _check_effects(effects, n)
    disturbance = _check_disturbance(disturbance, disturbance_hz, n)
    q = library.n_features
    mask = np.ones((q, n), bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (q, n):
        raise ValueError(f"mask must be (q, n) = {(q, n)} (library x states); got {mask.shape}.")
    method = resolve_method(segs, "auto")
    effects, not_testable = _testable(effects, segs, method)
    joint, _ = _joint_library(library, effects, segs[0].x[0], segs[0].beta[0])
    prob, smoothing = _problem(segs, library, effects, mask, cv_block, method)
    if prob.rows < 100:
        raise ValueError(
            f"the data give {prob.rows} regression rows; the statistical tests need at least 100."
        )
    if method == "given":
        prob.confirm, smoothing = _problem(segs, library, effects, mask, cv_block, "integral")
    if resolution is None:
        resolution = 1e-4 if method == "given" else 1e-3
    rules = Rules(
        alpha=alpha,
        alpha_find=alpha_find,
        min_explained=min_explained,
        min_gain=min_gain,
        min_share=min_share,
        resolution=resolution,
        max_effects=max_effects,
        min_explainable=min_explainable,
        min_size=min_size,
        confirm_resolution=1e-3,
        pairs=pairs,
    )
    prob, rules, processing = _states_decide(prob, rules)
    processing = resampled + processing
    if smoothing[0] > 1:
        processing.append(_smoothing_entry(*smoothing))
    by_name = {e.name: e for e in effects}

    def judge(ev, spec):
        setting = ev.setting if ev.setting is not None else by_name[ev.name].settings[0]
        trial = dict(spec, **{ev.name: setting})
        xi, se, offs = _fit_all(prob, trial, effects, q)
        every = _readings(effects, trial, offs, xi, se)
        return every[ev.name], implausible_with(effects, ev.name, spec, every)

    groups = [_group(e) for e in effects]
    sel = forward_select(prob, groups, rules, judge)
    slow = None
    if disturbance:
        eqs = [j for j in unexplained_equations(sel, n) if j in disturbance]
        shares = slow_equations(
            sel.resid_after, prob.t_rows, prob.segments, eqs, 2.0 * disturbance_hz
        )
        if shares:
            functions = prob.remove_slow(disturbance_hz)
            slow = {"shares": shares, "functions": functions, "hz": disturbance_hz}
            sel = forward_select(prob, groups, rules, judge)
    xi0, _, _ = _fit_all(prob, {}, effects, q)
    xi1, se1, offs = _fit_all(prob, sel.spec, effects, q)
    named = []
    readings = _readings(effects, sel.spec, offs, xi1, se1)
    for ev in sel.named:
        e = by_name[ev.name]
        raw = _coefs(e, offs[e.name], xi1, se1)
        coefs = {f"{tn} (eq {eq})": v for (tn, eq), v in raw.items()}
        named.append(dataclasses.replace(ev, coefficients=coefs, physical=readings[e.name]))
    named = tuple(named)
    names = tuple(state_names) if state_names is not None else tuple(f"x{i + 1}" for i in range(n))
    if len(names) != n:
        raise ValueError(f"state_names must name the {n} states; got {len(names)}.")
    settings = {e.name: sel.spec.get(e.name, e.settings[0]) for e in effects}
    gap = _gap(segs, joint, effects, settings, [xi0, xi1], gap_horizon)
    validation = None
    if validate is not None:
        horizon = gap["horizon"] if gap else gap_horizon
        validation = _validation(
            validate, library, joint, effects, mask, cv_block, xi0, xi1, sel, horizon
        )
    notes = _notes(sel, slow) + _gap_notes(gap, validation)
    named_names = {e.name for e in named}
    unexplained = set(unexplained_equations(sel, n)) | set(slow["shares"] if slow else {})
    return Discovery(
        equations=[j + 1 for j in range(n) if sel.find_before[j]["flagged"]],
        effects=named,
        rejected=tuple(r for r in sel.rejected if r.name not in named_names),
        tested=tuple(next((x for x in named if x.name == t_.name), t_) for t_ in sel.tested),
        unexplained=sorted(unexplained),
        find_before=sel.find_before,
        find_after=sel.find_after,
        residual_before=_norm_residual(prob, xi0, q, effects, {}),
        residual_after=_norm_residual(prob, xi1, q, effects, sel.spec),
        validation=validation,
        nominal_model=SINDyModel(jnp.asarray(xi0), joint, names),
        model=SINDyModel(jnp.asarray(xi1), joint, names),
        method=method,
        notes=notes,
        processing=tuple(processing),
        gap=gap,
        not_testable=tuple(not_testable),
        settings={e.name: settings[e.name] for e in effects if e.name in sel.spec},
        _inputs=functools.partial(_model_inputs, effects, settings),
    )


def _group(effect: Effect) -> Group:
    return Group(
        effect.name,
        effect.effect_equations,
        settings=effect.settings,
        setting_bounds=effect.setting_bounds if len(effect.settings) > 1 else None,
        setting_name=effect.setting_name or "setting",
        uses=effect.uses,
    )


def _testable(effects, segs, method: str):
    """The effects the data can test, and ``{"name", "reason"}`` of the others (an effect's
    ``applicable(signals)`` gives a reason on every segment)."""
    if not any(e.applicable for e in effects):
        return effects, []
    sigs = [segment_signals(f, interval_average=method != "given") for f in segs]
    keep, out = [], []
    for e in effects:
        reasons = [e.applicable(sig) for sig in sigs] if e.applicable else [None]
        if all(reasons):
            out.append({"name": e.name, "reason": str(reasons[0])})
        else:
            keep.append(e)
    if not keep:
        why = "; ".join(f"{d['name']}: {d['reason']}" for d in out)
        raise ValueError(f"no candidate effect can be tested on these data ({why}).")
    return tuple(keep), out


def _gap_notes(gap, validation) -> tuple[str, ...]:
    """A note for each gap the named effects widen (a model that simulates worse than the
    nominal one is not handed back silently)."""
    notes = []
    for label, g in (("the data", gap), ("the held-out data", (validation or {}).get("gap"))):
        if g is not None and g["after"] > g["before"] * (1 + 1e-6):
            notes.append(
                f"with the named effects the model simulates worse on {label} than the "
                f"nominal model (gap {g['before']:.4g} -> {g['after']:.4g} over "
                f"{g['horizon']:.3g} s windows): the rows favour them but a simulation does "
                "not; check the readings and the rows' method before simulating with it"
            )
    return tuple(notes)


def _validation_segments(validate):
    """Held-out data as segments on their original clocks."""
    if isinstance(validate, tuple):
        x, tv, uv, *rest = validate + (None,) * (4 - len(validate))
        segs = as_flights(x, t=tv, u=uv, x_dot=rest[0] if rest else None)
    else:
        segs = as_flights(validate)
    return _original_clocks(segs)


def _validation(validate, library, joint, effects, mask, cv_block, xi0, xi1, sel, horizon):
    segs, _ = _validation_segments(validate)
    method = resolve_method(segs, "auto")
    vprob, _ = _problem(segs, library, effects, mask, cv_block, method)
    q = library.n_features
    settings = {e.name: sel.spec.get(e.name, e.settings[0]) for e in effects}
    return {
        "residual_before": _norm_residual(vprob, xi0, q, effects, {}).tolist(),
        "residual_after": _norm_residual(vprob, xi1, q, effects, sel.spec).tolist(),
        "gap": _gap(segs, joint, effects, settings, [xi0, xi1], horizon),
    }
