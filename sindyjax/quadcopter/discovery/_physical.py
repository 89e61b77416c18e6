"""The augmented model: refit, physical readings, plausibility and identifiability.

* :func:`final_fit`: least squares (masked STLSQ at threshold 0) of every equation on the
  paper's template plus the named effects' terms, with HAC standard errors.
* :func:`vehicle_constants`: mass ``1/Xi(f10, eq 9)``, inertias ``1/Xi(f11, 10)``,
  ``1/Xi(f13, 11)``, ``1/Xi(f15, 12)`` and gravity ``Xi(f1, 9)``, with delta-method standard
  errors; a constant is "identified" when its relative standard error is below 2% and its
  column is not collinear with another (see :func:`identifiability`).
* :func:`identifiability`: coefficient pairs whose estimates are correlated beyond 0.99 on
  this flight, e.g. thrust/mass and gravity in eq 9 when the closed loop holds the thrust at
  ``m g`` (near hover ``beta1 cos(theta) cos(phi)`` is almost constant, so ``1/m`` and ``g``
  trade off): the flight cannot separate them.
* :func:`judge_candidate`: a candidate's physical reading in the trial model, its plausible
  range and, for a filtered setting (the motor lag), a causality check: a real lag responds
  after an input step; a smoothing derivative estimate (Savitzky-Golay, splines) spreads the
  step symmetrically, so the time-reversed filter explains the residual about as well.
"""

from __future__ import annotations

import math

import numpy as np

from ..._host import to_device
from ...discrepancy import (
    call_interpret,
    hac_covariance,
    implausible_with,
    lstsq_fit,
    reading_order,
)
from ...identification import Library
from ...model import SINDyModel
from .._library import PAPER_NAMES, STATE_NAMES
from ._gap import full_features
from ._signals import Nominal

__all__ = ["final_fit", "identifiability", "judge_candidate", "model_of", "vehicle_constants"]

#: (row, column) of 1/m, 1/I_xx, 1/I_yy, 1/I_zz and g in the paper's Xi (0-based).
_INV_MASS, _INV_INERTIA, _GRAVITY = (9, 8), ((10, 9), (12, 10), (14, 11)), (0, 8)


def _equation_design(prob, spec: dict, effects: tuple, j: int, blocks: dict):
    """Equation ``j``'s allowed columns (the paper's template, then the named effects' terms)
    and their rows in the full catalogue coefficient matrix."""
    cols = [prob.paper[:, prob.mask[:, j]]]
    rows = list(np.flatnonzero(prob.mask[:, j]))
    off = 16
    for e in effects:
        idx = [i for i, q in enumerate(e.equations) if j + 1 in q]
        if e.name in spec and idx:
            if e.name not in blocks:
                blocks[e.name] = prob.block(e, spec[e.name])
            cols.append(blocks[e.name][:, idx])
            rows += [off + i for i in idx]
        off += len(e.term_names)
    return np.concatenate(cols, axis=1), np.asarray(rows, int)


def final_fit(prob, spec: dict, effects: tuple):
    """Least squares of every equation on its template; HAC standard errors and correlations.

    Each equation is fitted on its allowed columns only (the paper's template plus the named
    effects' terms; masked STLSQ at threshold 0 is the same least squares), scaled, by
    :func:`sindyjax.discrepancy.lstsq_fit`: on long logs the normal equations with a
    refinement step, else (and for any rank-deficient design) the SVD's minimum-norm solution.

    Returns ``(xi, se, corr)``: coefficients and standard errors ``(q, 12)`` on the full
    catalogue features, and per equation the correlation matrix of its free coefficients
    (``{j: (rows, corr)}``).
    """
    q = 16 + sum(len(e.term_names) for e in effects)
    xi = np.zeros((q, 12))
    se = np.full_like(xi, np.nan)
    corr, blocks = {}, {}
    for j in range(12):
        a, rows = _equation_design(prob, spec, effects, j, blocks)
        coef, r, _ = lstsq_fit(a, prob.b[:, j])
        xi[rows, j] = coef
        cov = hac_covariance(a, r)
        se[rows, j] = np.sqrt(np.clip(np.diag(cov), 0, None))
        # Correlation of the estimates from the design alone (independent of the noise).
        s = a / _col_scale(a)
        g = np.linalg.pinv(s.T @ s)
        d = np.sqrt(np.clip(np.diag(g), 1e-300, None))
        corr[j] = (rows, g / np.outer(d, d))
    if not np.all(np.isfinite(xi)):
        raise ValueError(
            "the augmented model's least squares is not finite: the regression rows hold "
            "NaN or inf; drop the non-finite samples from the log"
        )
    return xi, se, corr


def _col_scale(a):
    s = np.sqrt(np.mean(a**2, axis=0))
    return np.where(s > 0, s, 1.0)


def _inverse(xi, se, ij):
    v = xi[ij]
    if v == 0 or not np.isfinite(v):
        return math.nan, math.nan
    return float(1.0 / v), float(se[ij] / v**2) if np.isfinite(se[ij]) else math.nan


def vehicle_constants(xi, se=None) -> Nominal:
    """Mass, inertias and gravity read off a coefficient matrix (with standard errors)."""
    xi = np.asarray(xi)
    se = np.full_like(xi, np.nan) if se is None else np.asarray(se)
    mass, mass_sd = _inverse(xi, se, _INV_MASS)
    inertia = [_inverse(xi, se, ij) for ij in _INV_INERTIA]
    return Nominal(
        mass=mass,
        inertia=tuple(v for v, _ in inertia),
        gravity=float(xi[_GRAVITY]),
        mass_std=mass_sd,
        inertia_std=tuple(s for _, s in inertia),
        gravity_std=float(se[_GRAVITY]),
    )


def _column_names(effects, spec):
    names = list(PAPER_NAMES)
    for e in effects:
        names += [f"{t} [{e.name}]" for t in e.term_names]
    return names


def _relative_se(xi, se, i, j):
    v = abs(xi[i, j])
    return float(se[i, j] / v) if v > 0 and np.isfinite(se[i, j]) else math.inf


def identifiability(
    corr: dict, xi, se, effects, spec, limit: float = 0.99, rel: float = 0.02
) -> tuple[dict, ...]:
    """Coefficient pairs of one equation that the flight cannot separate.

    A pair is reported when its estimates correlate beyond ``limit`` AND one of the two has a
    relative standard error above ``rel`` (a correlated pair that is still pinned down to 2%
    is measured well enough).
    """
    names = _column_names(effects, spec)
    out = []
    for j, (rows, c) in corr.items():
        iu = np.triu_indices(len(rows), 1)
        for a, b in zip(*iu, strict=True):
            loose = max(_relative_se(xi, se, rows[a], j), _relative_se(xi, se, rows[b], j))
            if abs(c[a, b]) > limit and loose > rel:
                na, nb = names[rows[a]], names[rows[b]]
                why = (
                    f"the coefficients of {na} and {nb} are {c[a, b]:+.3f} correlated: these "
                    "columns barely vary independently on this flight, so only a combination "
                    "of the two coefficients is measured"
                )
                if j == 8 and {int(rows[a]), int(rows[b])} == {0, 9}:
                    why = (
                        f"thrust/mass (f10) and gravity (f1) are {c[a, b]:+.3f} correlated: "
                        "near hover the closed loop holds beta1 cos(theta) cos(phi) at about "
                        "-m g, so the flight measures (thrust/mass - g), not mass and gravity "
                        "apart; mass is not identified"
                    )
                out.append(
                    {
                        "equation": j + 1,
                        "terms": [na, nb],
                        "columns": [int(rows[a]), int(rows[b])],
                        "correlation": float(c[a, b]),
                        "why": why,
                    }
                )
    return tuple(out)


#: Equations whose left-hand sides share units (positions, angles, velocities, rates).
_GROUPS = ((0, 1, 2), (3, 4, 5), (6, 7, 8), (9, 10, 11))
#: Below this fraction of its group's largest variation an equation's left-hand side is
#: round-off (a noise-free flight that never moves that state): nothing is measured there.
EXCITATION = 1e-8


def unexcited(b, mask) -> tuple[dict, ...]:
    """Identifiability entries of the equations the flight does not excite.

    An equation whose left-hand side (rows ``b (r, 12)``) varies by less than
    :data:`EXCITATION` of the most varying one of its group carries round-off only: its
    coefficients (say ``1 / I_xx`` on a flight that never rolls) fit the round-off, with
    standard errors that look small. Each such equation gets an entry with every template
    column of it (so the constants read there are not identified) and ``"excited": False``.
    """
    sd = np.std(np.asarray(b), axis=0)
    names = ("x", "y", "z", "yaw", "pitch", "roll", "v_x", "v_y", "v_z", "p", "q", "r")
    out = []
    for group in _GROUPS:
        top = max(group, key=lambda j: sd[j])
        for j in group:
            if sd[j] <= EXCITATION * sd[top] or sd[top] == 0:
                cols = [int(i) for i in np.flatnonzero(np.asarray(mask)[:, j])]
                out.append(
                    {
                        "equation": j + 1,
                        "terms": [PAPER_NAMES[i] for i in cols],
                        "columns": cols,
                        "correlation": None,
                        "excited": False,
                        "why": f"the left-hand side of eq {j + 1} varies by "
                        f"{sd[j]:.2g}, {sd[j] / max(sd[top], 1e-300):.2g} of eq {top + 1}'s "
                        f"(round-off): the flight never moves {names[j]}, so its "
                        "coefficients are not measured",
                    }
                )
    return tuple(out)


def excited_states(x) -> np.ndarray:
    """Boolean ``(12,)``: the states that vary by more than :data:`EXCITATION` of the most
    varying state of their group (the others are round-off on this flight)."""
    sd = np.std(np.asarray(x), axis=0)
    out = np.ones(12, bool)
    for group in _GROUPS:
        top = max(sd[j] for j in group)
        for j in group:
            out[j] = top > 0 and sd[j] > EXCITATION * top
    return out


def _confounded(idents, equation: int, column: int) -> bool:
    return any(i["equation"] == equation and column in i["columns"] for i in idents)


def physical_summary(nominal: Nominal, idents, named_readings: dict) -> dict:
    """The ``physical`` entry of the report: vehicle constants with ``identified`` flags.

    A constant is identified when its relative standard error is at most 2% and its column
    is not in a confounded pair (:func:`identifiability`).
    """

    def ok(v, s, confounded):
        finite = np.isfinite(v) and np.isfinite(s)
        return bool(finite and abs(s) <= 0.02 * abs(v) and not confounded)

    mass_conf = _confounded(idents, 9, _INV_MASS[0])
    inertia = tuple(
        (v, s, "kg m^2", ok(v, s, _confounded(idents, 10 + i, _INV_INERTIA[i][0])))
        for i, (v, s) in enumerate(zip(nominal.inertia, nominal.inertia_std, strict=True))
    )
    return {
        "mass": (
            nominal.mass,
            nominal.mass_std,
            "kg",
            ok(nominal.mass, nominal.mass_std, mass_conf),
        ),
        "inertia": inertia,
        "gravity": (nominal.gravity, nominal.gravity_std, "m/s^2", not mass_conf),
        "effects": dict(named_readings),
    }


def effect_coefficients(effect, offset: int, xi, se) -> dict:
    """``{(term, eq): (value, std)}`` of one effect's block in the full coefficient matrix."""
    coefs = {}
    for i, (tn, q) in enumerate(zip(effect.term_names, effect.equations, strict=True)):
        for eq in q:
            coefs[(tn, eq)] = (float(xi[offset + i, eq - 1]), float(se[offset + i, eq - 1]))
    return coefs


def offsets(effects) -> dict:
    """Row offset of every effect's block in the full coefficient matrix."""
    out, off = {}, 16
    for e in effects:
        out[e.name] = off
        off += len(e.term_names)
    return out


def reading(effect, xi, se, offset, setting, interval, others=None):
    """An effect's physical reading in a fitted model (the lag's tau from its interval);
    ``others``: the readings of the effects it uses, when they are in the model."""
    if effect.interpret is None:
        return {}
    coefs = effect_coefficients(effect, offset, xi, se)
    nominal = vehicle_constants(xi, se)
    out = dict(call_interpret(effect, coefs, nominal, setting, others=others))
    if interval is not None and "tau" in out:
        lo, hi = interval
        out["tau"] = (1e3 * setting, 1e3 * (hi - lo) / 3.92, "ms")
    return out


def _increments(prob, effect, spec, fwd_cols, rev_cols):
    """Summed RSS drops of the causal columns over the anticausal ones and vice versa."""
    inc_fwd = inc_rev = 0.0
    for eq in effect.effect_equations:
        j = eq - 1
        idx = [i for i, q in enumerate(effect.equations) if eq in q]
        base, _ = prob.design(j, spec)
        f, r = fwd_cols[:, idx], rev_cols[:, idx]
        b = prob.b[:, j]
        rss_f = _rss(np.concatenate([base, f], axis=1), b)
        rss_r = _rss(np.concatenate([base, r], axis=1), b)
        rss_fr = _rss(np.concatenate([base, f, r], axis=1), b)
        inc_fwd += rss_r - rss_fr
        inc_rev += rss_f - rss_fr
    return inc_fwd, inc_rev


def _rss(a, b):
    _, r, _ = lstsq_fit(a, b)
    return float(r @ r)


def _causality(prob, effect, spec, setting) -> str:
    """Why a filtered setting looks non-causal ("" if it does not).

    Both the causal filter and its time-reversed (anticipating) twin enter one fit: for a
    real lag the anticipating columns add nothing once the causal ones are in; a symmetric
    smoothing artefact needs both about equally.
    """
    fwd_cols = prob.block(effect, setting)
    rev_cols = prob.reversed_block(effect, setting)
    inc_fwd, inc_rev = _increments(prob, effect, spec, fwd_cols, rev_cols)
    if inc_fwd > 0 and inc_rev >= 0.5 * inc_fwd:
        share = 100 * inc_rev / inc_fwd
        return (
            f"not causal: an anticipating (time-reversed) filter adds {share:.0f}% "
            "as much as the causal one, i.e. the residual anticipates input steps: the "
            "signature of a smoothing (non-causal) derivative estimate, not of a motor lag"
        )
    return ""


def readings(effects, spec, xi, se, intervals=None) -> dict:
    """``{name: reading}`` of the effects in ``spec`` (at their settings) in the fit
    ``(xi, se)``, each after the effects whose readings it uses; ``intervals``: the
    settings' 95% intervals by name."""
    offs, out, intervals = offsets(effects), {}, intervals or {}
    for e in reading_order([e for e in effects if e.name in spec]):
        out[e.name] = reading(e, xi, se, offs[e.name], spec[e.name], intervals.get(e.name), out)
    return out


def judge_candidate(prob, effects, ev, spec):
    """Physical reading of a candidate in its trial model and why it is not physical."""
    effect = next(e for e in effects if e.name == ev.name)
    setting = ev.setting if ev.setting is not None else effect.settings[0]
    trial = dict(spec, **{effect.name: setting})
    xi, se, _ = final_fit(prob, trial, effects)
    every = readings(effects, trial, xi, se, {effect.name: ev.setting_interval})
    phys = every[effect.name]
    why = implausible_with(effects, effect.name, spec, every)
    if not why and ev.setting is not None and effect.aux is not None:
        why = _causality(prob, effect, spec, setting)
    return phys, why


def model_of(xi_full, effects, spec) -> SINDyModel:
    """A :class:`SINDyModel` on the paper's library plus the named effects' terms."""
    keep, names, chosen = list(range(16)), list(PAPER_NAMES), []
    off = 16
    for e in effects:
        k = len(e.term_names)
        if e.name in spec:
            keep += list(range(off, off + k))
            names += [f"{t} [{e.name}]" for t in e.term_names]
            chosen.append(e)
        off += k
    fn = full_features(tuple(chosen))
    lib = Library(lambda x, z: fn(x, z), tuple(names))
    return SINDyModel(to_device(xi_full[keep]), lib, STATE_NAMES)
