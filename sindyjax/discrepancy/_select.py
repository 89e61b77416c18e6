"""The one forward-selection engine of :func:`discover` and :func:`find_and_name`.

Find: per equation, the residual of the current model and the Durbin-Watson whiteness test
(:func:`whiteness_test`; for integral rows, whose noise is MA(1) between differenced state
noise and white timing errors, :func:`ma1_structure_test` on lags 2-10 instead: the
differenced DW null flagged eqs 10-11 on 5/5 logs with 1 ms timestamp jitter); an equation
disagrees when the one-sided p-value is below
``alpha_find / n`` (Bonferroni) AND its residual RMS exceeds ``resolution`` times the RMS of
its target (below that the rows' own quadrature error and round-off dominate: a noise-free
log is not "unexplained" everywhere).

Name: every candidate group (an effect at its polished setting) is added to the current model
and must pass, to be named:

1. statistical evidence: the HAC Wald test of its group, ``p < alpha``, and the
   Schwarz-penalised evidence ``W - k ln(r) > 0``;
2. practical significance, held out (blocked 5-fold cross-validation over its equations,
   ``G = CV_without - CV_with``):

   a. it removes at least ``min_explainable`` (50%) of the *explainable* held-out
      discrepancy ``CV_without - CV_floor``, where the noise floor ``CV_floor`` is the
      held-out error of the saturated model (every testable candidate added at once;
      capped at ``CV_with``): a candidate that soaks up a sliver of a larger residual,
      e.g. an uncatalogued moment, does not pass;
   b. and it is material, on either scale: ``G`` is at least ``min_gain`` (3%) of the
      held-out error ``CV_without``, or the held-out RMS it removes is at least
      ``min_size`` (1%) of its equations' signal RMS. The first scale decides where the
      noise is small against the effect (a real effect at its documented magnitude gains
      5-27%, at a quarter of it <= 2.3%, nulls <= 0.4%:
      ``benchmarks/results/discrepancy_detection.json``); the second where noise dominates
      the held-out error (3% state noise on integral rows: rotor drag and Euler kinematics
      remove only 0.3-0.9% of the held-out error but 5-8% of the signal RMS; the largest
      null candidate passing the other rules removes 0.5%:
      ``benchmarks/results/discrepancy_mixture.json``, ``discrepancy_nulls.json``);

   and in-sample it must explain at least ``min_explained`` of the excess residual (above
   the noise floor) of the disagreeing equations it enters, and what it explains must exceed
   ``resolution`` times the signal;
3. a setting (if any) that is identified: its optimum and 95% interval inside the search
   range, not at its edge;
4. physics (the ``judge`` callback of :func:`discover`): plausible readings, a causal filter.

Among passing candidates the largest evidence is tried first, except that one adding nothing
significant once a passing candidate with fewer coefficients (on a shared equation) is in goes
after that simpler one. Candidates failing 3-4 are ``rejected`` with the reason; the residual
they would absorb stays ``unexplained``. The first passing candidate in that order is added;
repeat. With ``Rules.pairs``, when no single candidate passes, pairs of candidates sharing an
equation are tested together by the same rules at the family-wise level ``alpha / pairs
searched``, each member significant given the other, and the best passing pair is added
(effects that only explain together, as a drag and a constant force do for drag on airspeed in
wind). Once no candidate passes, a named group that adds nothing significant with every other
named group in, once an untried one with fewer coefficients on its equations is in, gives way
to it if that one passes every rule in its place (:func:`_parsimony`: a step's Occam order only
sees the candidates passing at that step). Finally every named group must carry at least
``min_share`` (10%) of the held-out improvement its equations gained over the nominal model
(drop-one cross-validation), else it is rejected too.

After naming: where a named effect's equations still hold structure in their held-out
residual, its reading gets a ``caveat`` (possibly biased by something outside the catalogue)
and those equations stay ``unexplained`` (:func:`heldout_structure`); a named effect that adds
nothing significant once another catalogued candidate is in is reported as not separable from
it (:func:`separability`), instead of silently picking one.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from ._evidence import EffectEvidence
from ._profile import SettingProfile, equation_rss, polish_setting, profile_interval
from ._stats import (
    blocked_cv_residual,
    blocked_cv_rss,
    chi2_sf,
    lstsq_fit,
    ma1_structure_test,
    wald_test,
    whiteness_test,
)

__all__ = ["Group", "Rules", "Selection", "find", "forward_select"]


@dataclasses.dataclass(frozen=True)
class Rules:
    """The decision rules (see the module docstring); defaults are those of :func:`discover`.

    ``pairs``: search pairs of candidates when no single one passes (off by default: the
    quadcopter's catalogue is validated one candidate at a time; the generic
    :func:`sindyjax.discrepancy.discover` turns it on).
    """

    alpha: float = 1e-4
    alpha_find: float = 1e-3
    min_explained: float = 0.25
    min_gain: float = 0.03
    min_share: float = 0.1
    resolution: float = 1e-4
    max_effects: int = 4
    confirm_resolution: float = 1e-3
    min_explainable: float = 0.5
    min_size: float = 0.01
    pairs: bool = False

    def __post_init__(self):
        for name in ("alpha", "alpha_find"):
            v = getattr(self, name)
            if not 0 < v < 1:
                raise ValueError(f"{name} must lie in (0, 1); got {v}.")
        for name in ("min_explained", "min_gain", "min_share", "min_explainable", "min_size"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must lie in [0, 1]; got {v}.")
        if not self.resolution >= 0:
            raise ValueError(f"resolution must be non-negative; got {self.resolution}.")
        if int(self.max_effects) < 0:
            raise ValueError(f"max_effects must be non-negative; got {self.max_effects}.")


@dataclasses.dataclass(frozen=True)
class Group:
    """A candidate group: its name, equations (1-based) and optional setting search.

    ``uses``: the groups whose readings this one's reading goes through (a wind read through
    a drag coefficient); a named group that another named group uses is held to the
    ``min_share`` rule together with its users (dropping the drag would drop the wind's
    reading too).
    """

    name: str
    effect_equations: tuple[int, ...]
    settings: tuple = (None,)
    setting_bounds: tuple[float, float] | None = None
    setting_name: str = ""
    uses: tuple[str, ...] = ()

    @property
    def has_setting(self) -> bool:
        return len(self.settings) > 1 and self.setting_bounds is not None


@dataclasses.dataclass(frozen=True)
class Selection:
    """Outcome of :func:`forward_select`."""

    spec: dict
    named: tuple[EffectEvidence, ...]
    structured: tuple[int, ...]
    inseparable: tuple[dict, ...]
    rejected: tuple[EffectEvidence, ...]
    tested: tuple[EffectEvidence, ...]
    find_before: tuple[dict, ...]
    find_after: tuple[dict, ...]
    resid_before: np.ndarray
    resid_after: np.ndarray


def find(prob, spec: dict, rules: Rules):
    """Per-equation whiteness statistics and residuals of the model ``spec``.

    Rows with a ``confirm`` attribute (logged-derivative rows of a flight, whose states give
    the held-input integral rows too) count an equation as disagreeing only if the integral
    rows of the same model also flag it, at ``rules.confirm_resolution``: a differentiator's
    coloured error is in dx but not in the states, a real effect is in both. The confirmation
    uses :func:`~._stats.ma1_structure_test` (autocorrelations at lags 2-10), not the
    differenced DW null: the integral rows' noise mixes differenced state noise (DW = 3) with
    white errors (timestamp jitter against the held input: DW = 2.08 measured at 1 ms, which
    the differenced null flags on every log), and any such MA(1) noise has no correlation
    beyond lag 1. Each entry then carries ``"derivative_flagged"`` and the integral rows'
    ``"integral"`` statistics.
    """
    # Integral rows: differenced state noise plus white timing errors (MA(1) noise).
    null = "ma1" if getattr(prob, "mode", "") == "integral" else "white"
    out, resid = _find(prob, spec, rules, null)
    confirm = getattr(prob, "confirm", None)
    if confirm is not None:
        rules_c = dataclasses.replace(rules, resolution=rules.confirm_resolution)
        check, _ = _find(confirm, spec, rules_c, "ma1")
        for w, c in zip(out, check, strict=True):
            w["derivative_flagged"] = w["flagged"]
            w["integral"] = {k: c[k] for k in ("dw", "p", "relative", "flagged")}
            w["flagged"] = bool(w["flagged"] and c["flagged"])
    return out, resid


def _find(prob, spec: dict, rules: Rules, null: str):
    out, resid = [], np.zeros_like(prob.b)
    for j in range(prob.n_eq):
        _, r, _ = lstsq_fit(prob.design(j, spec)[0], prob.b[:, j])
        resid[:, j] = r
        w = ma1_structure_test(r) if null == "ma1" else whiteness_test(r, null)
        w["relative"] = float(np.sqrt(np.mean(r**2)) / max(prob.scale[j], 1e-300))
        w["flagged"] = bool(
            w["relative"] > rules.resolution and w["p"] < rules.alpha_find / prob.n_eq
        )
        out.append(w)
    return tuple(out), resid


class _CV:
    """Blocked-CV residual sums of each equation, cached by model; and the in-sample ones
    (:meth:`rss`), which every candidate of a step compares against."""

    def __init__(self, prob):
        self.prob, self._cache, self._rss = prob, {}, {}

    def __call__(self, spec: dict, j: int) -> float:
        key = (tuple(sorted(spec.items(), key=lambda kv: kv[0])), j)
        if key not in self._cache:
            a, _ = self.prob.design(j, spec)
            self._cache[key] = blocked_cv_rss(a, self.prob.b[:, j], self.prob.folds)
        return self._cache[key]

    def rss(self, spec: dict, j: int) -> float:
        """In-sample residual sum of squares of equation ``j`` for the model ``spec``."""
        key = (tuple(sorted(spec.items(), key=lambda kv: kv[0])), j)
        if key not in self._rss:
            _, r, _ = lstsq_fit(self.prob.design(j, spec)[0], self.prob.b[:, j])
            self._rss[key] = float(r @ r)
        return self._rss[key]


def _equations(prob, group: Group):
    return [e - 1 for e in group.effect_equations if e - 1 < prob.n_eq]


def _setting(prob, group, spec, eqs):
    """Polished setting, its interval and why it is not identified ("" when it is)."""
    if not group.has_setting:
        return group.settings[0], None, ""
    profile = SettingProfile(prob, group.name, spec, eqs)
    s = polish_setting(prob, group, spec, eqs, profile)
    lo_hi = profile_interval(prob, group, spec, eqs, s, profile)
    lo, hi = group.setting_bounds
    what = group.setting_name or "setting"
    if s <= lo * 1.02 or s >= hi / 1.02:
        return s, lo_hi, f"{what} = {s:.4g} at the edge of its search range [{lo:g}, {hi:g}]"
    if lo_hi[0] <= lo * 1.001 or lo_hi[1] >= hi / 1.001:
        why = (
            f"{what} not identified: its 95% interval [{lo_hi[0]:.3g}, {lo_hi[1]:.3g}] reaches "
            f"the edge of the search range [{lo:g}, {hi:g}]"
        )
        return s, lo_hi, why
    return s, lo_hi, ""


def _statistics(prob, names, spec, trial, eqs, cv):
    """Wald, dof, CV sums and in-sample RSS before/after, over the group's equations
    (``names``: the candidates whose columns are tested together)."""
    w_total, k_total, cv0, cv1, rss0, rss1 = 0.0, 0, 0.0, 0.0, {}, {}
    for j in eqs:
        a1, labels = prob.design(j, trial)
        group_cols = np.array([lab[0] in names for lab in labels])
        w, k, _, _, r1 = wald_test(a1, prob.b[:, j], group_cols)
        w_total, k_total = w_total + w, k_total + k
        rss0[j], rss1[j] = cv.rss(spec, j), float(r1 @ r1)
        cv0, cv1 = cv0 + cv(spec, j), cv1 + cv(trial, j)
    return w_total, k_total, cv0, cv1, rss0, rss1


def _reasons(ev: EffectEvidence, rules: Rules) -> list[str]:
    reasons = []
    if not ev.p_value < rules.alpha:
        reasons.append(f"not significant (p = {ev.p_value:.2g} >= {rules.alpha:g})")
    if not ev.evidence > 0:
        reasons.append(f"does not pay for itself (evidence {ev.evidence:.1f} <= 0)")
    if not ev.explainable_gain >= rules.min_explainable:
        reasons.append(
            f"removes only {100 * ev.explainable_gain:.0f}% of the explainable held-out "
            f"discrepancy of its equations (rule: >= {100 * rules.min_explainable:g}%)"
        )
    if not (ev.cv_gain >= rules.min_gain or ev.size >= rules.min_size):
        reasons.append(
            f"not material: held-out gain {100 * ev.cv_gain:.2f}% of the error (rule: >= "
            f"{100 * rules.min_gain:g}%) and {100 * ev.size:.2f}% of the signal RMS (rule: "
            f">= {100 * rules.min_size:g}%)"
        )
    if np.isfinite(ev.explained) and ev.explained < rules.min_explained:
        reasons.append(
            f"explains only {100 * ev.explained:.0f}% of the excess residual in the "
            "disagreeing equations"
        )
    return reasons


def _evidence(prob, name, eqs, stats, dof, floor, current) -> EffectEvidence:
    """The evidence of a candidate (or pair) from its statistics over its equations ``eqs``:
    ``stats = (wald, k, cv0, cv1, rss0, rss1)``, ``floor`` the saturated model's CV error."""
    w, k, cv0, cv1, rss0, rss1 = stats
    explainable = cv0 - min(floor, cv1)
    gain_rel = (cv0 - cv1) / explainable if explainable > 0 else 0.0
    size = math.sqrt(max(cv0 - cv1, 0.0) / (prob.rows * len(eqs))) / max(
        float(np.sqrt(np.mean(prob.scale[eqs] ** 2))), 1e-300
    )
    # The naming rules judge the rows they fit: the share explained is of the equations these
    # rows flag (before the integral-row confirmation, which only decides what is reported
    # as a discrepancy); without that share, spurious effects soak up a differentiator's
    # coloured error (AR(1) dx: 2 of 20 null logs named, measured).
    flagged = [j for j in eqs if current[j].get("derivative_flagged", current[j]["flagged"])]
    excess = sum(max(rss0[j] - prob.rows * current[j]["noise_var"], 0.0) for j in flagged)
    explained = sum(rss0[j] - rss1[j] for j in flagged) / excess if excess > 0 else math.nan
    return EffectEvidence(
        name=name,
        equations=tuple(e + 1 for e in eqs),
        wald=w,
        dof=dof,
        p_value=float(chi2_sf(w, max(dof, 1))) if k else 1.0,
        evidence=w - dof * math.log(prob.rows) if k else -math.inf,
        cv_gain=1.0 - cv1 / cv0 if cv0 > 0 else 0.0,
        explainable_gain=float(gain_rel),
        size=float(size),
        explained=explained if (flagged and excess > 0) else math.nan,
    )


def evaluate(
    prob, group: Group, spec: dict, current, rules: Rules, cv, saturated
) -> EffectEvidence:
    """Test adding ``group`` to ``spec``: setting, Wald, evidence, CV gain, explained share."""
    eqs = _equations(prob, group)
    setting, interval, edge = _setting(prob, group, spec, eqs)
    trial = dict(spec, **{group.name: setting})
    w, k, cv0, cv1, rss0, rss1 = _statistics(prob, {group.name}, spec, trial, eqs, cv)
    floor = sum(cv(dict(saturated, **trial), j) for j in eqs)
    dof = k + (1 if group.has_setting else 0)
    ev = _evidence(prob, group.name, eqs, (w, k, cv0, cv1, rss0, rss1), dof, floor, current)
    ev = dataclasses.replace(
        ev,
        setting=None if not group.has_setting else float(setting),
        setting_interval=interval,
    )
    reasons = _reasons(ev, rules) + ([edge] if edge else [])
    # What it explains must exceed the rows' resolution (round-off, quadrature error).
    removed = math.sqrt(max(sum(rss0[j] - rss1[j] for j in eqs), 0.0) / (prob.rows * len(eqs)))
    floor = rules.resolution * float(np.sqrt(np.mean(prob.scale[eqs] ** 2)))
    if not removed > floor:
        reasons.append(
            f"what it explains (RMS {removed:.2g}) is below the rows' resolution "
            f"({rules.resolution:g} x the signal = {floor:.2g})"
        )
    return dataclasses.replace(ev, reason="; ".join(reasons))


def _pair_evidence(prob, pair, spec, current, rules, cv, saturated, n_pairs):
    """Evidence of two candidates added together, and of each given the other.

    The pair is judged by the rules of a single candidate on the union of its equations, at
    the family-wise level ``alpha / n_pairs`` (Bonferroni over the pairs searched); each
    member must also be significant at that level given the other (a real effect paired
    with a passenger does not carry the passenger in).
    """
    g1, g2 = pair
    union = Group(
        f"{g1.name}+{g2.name}", tuple(sorted(set(g1.effect_equations) | set(g2.effect_equations)))
    )
    eqs = _equations(prob, union)
    trial = dict(spec, **{g1.name: g1.settings[0], g2.name: g2.settings[0]})
    w, k, cv0, cv1, rss0, rss1 = _statistics(prob, {g1.name, g2.name}, spec, trial, eqs, cv)
    floor = sum(cv(dict(saturated, **trial), j) for j in eqs)
    ev = _evidence(prob, union.name, eqs, (w, k, cv0, cv1, rss0, rss1), k, floor, current)
    family = dataclasses.replace(rules, alpha=rules.alpha / max(n_pairs, 1))
    reasons = _reasons(ev, family)
    members = []
    for g, other in ((g1, g2), (g2, g1)):
        base = dict(spec, **{other.name: other.settings[0]})
        mw, mk, *_ = _statistics(prob, {g.name}, base, trial, _equations(prob, g), cv)
        p = float(chi2_sf(mw, max(mk, 1))) if mk else 1.0
        if not p < family.alpha:
            reasons.append(f"{g.name} adds nothing significant given {other.name} (p = {p:.2g})")
        members.append(
            dataclasses.replace(
                ev,
                name=g.name,
                equations=tuple(e for e in g.effect_equations if e - 1 < prob.n_eq),
                wald=mw,
                dof=mk,
                p_value=p,
                evidence=mw - mk * math.log(prob.rows) if mk else -math.inf,
                caveat="",
                together=other.name,
            )
        )
    return ev, "; ".join(reasons), members


def _pair_step(prob, groups, spec, current, rules, cv, judge, last):
    """When no single candidate passes: the best pair that passes together, or ``None``.

    Pairs are searched among candidates without a setting search that share an equation
    (drag on airspeed is, on ground speed, a drag plus a force fixed by the wind: neither
    alone explains enough to be named).
    """
    free = [g for g in groups if g.name not in spec and not g.has_setting]
    pairs = [
        (a, b)
        for i, a in enumerate(free)
        for b in free[i + 1 :]
        if set(a.effect_equations) & set(b.effect_equations)
    ]
    if not pairs:
        return None
    saturated = dict({g.name: g.settings[0] for g in groups}, **spec)
    scored = []
    for pair in pairs:
        ev, why, members = _pair_evidence(
            prob, pair, spec, current, rules, cv, saturated, len(pairs)
        )
        if not why:
            scored.append((ev.evidence, members))
    for _, members in sorted(scored, key=lambda s: -s[0]):
        judged, ok = [], True
        for m in members:
            other = next(x for x in members if x is not m)
            physical, why = (
                judge(m, dict(spec, **{other.name: None})) if judge is not None else ({}, "")
            )
            if why:
                last[m.name] = dataclasses.replace(m, physical=physical, reason=why)
                ok = False
                break
            judged.append(dataclasses.replace(m, physical=physical, named=True))
        if ok:
            return judged
    return None


def _step(prob, groups, spec, current, rules, cv, judge, last, rejected):
    """One forward step: the best candidate that passes every rule, or ``None``."""
    saturated = dict({g.name: g.settings[0] for g in groups}, **spec)
    results = [
        evaluate(prob, g, spec, current, rules, cv, saturated) for g in groups if g.name not in spec
    ]
    for ev in results:
        last[ev.name] = ev
    passing = sorted((e for e in results if not e.reason), key=lambda e: -e.evidence)
    for ev in _occam(prob, groups, passing, spec, rules, cv):
        physical, why = judge(ev, spec) if judge is not None else ({}, "")
        ev = dataclasses.replace(ev, physical=physical)
        if why:
            rejected[ev.name] = last[ev.name] = dataclasses.replace(ev, reason=why)
            continue
        rejected.pop(ev.name, None)
        return [dataclasses.replace(ev, named=True)]
    if rules.pairs:
        pair = _pair_step(prob, groups, spec, current, rules, cv, judge, last)
        if pair is not None:
            for ev in pair:
                rejected.pop(ev.name, None)
            return pair
    return None


def _occam(prob, groups, ordered, spec, rules, cv):
    """Passing candidates in the order they are tried: by evidence, except that one that adds
    nothing significant (HAC Wald, ``p >= alpha``) once a passing candidate with fewer
    coefficients on a shared equation is in goes after that simpler one. Near hover the
    wind's force through the rotor plane (6 coefficients) and a constant force (2) make
    nearly the same columns; the Schwarz penalty alone let the wind win on 2 of 10 flights
    with a constant force hidden (measured)."""
    out = list(ordered)
    i = 0
    while i < len(out):
        ev = out[i]
        for other in out[i + 1 :]:
            if other.dof >= ev.dof or not set(other.equations) & set(ev.equations):
                continue
            base = dict(spec, **{other.name: _setting_of(groups, other)})
            trial = dict(base, **{ev.name: _setting_of(groups, ev)})
            w, k, *_ = _statistics(prob, {ev.name}, base, trial, _equations_of(prob, ev), cv)
            p = float(chi2_sf(w, max(k, 1))) if k else 1.0
            if p >= rules.alpha:
                out.remove(other)
                out.insert(i, other)
                break
        else:
            i += 1
    return out


def _parsimony(prob, groups, spec, named, rules, cv, judge, last, rejected):
    """Named effects that give way to a simpler one, once every effect is in.

    A step's Occam order (:func:`_occam`) compares the candidates that pass at that step. A
    simpler one can fail there only because an effect named later is missing: with a
    constant force on the independent plant, the wind's force through the rotor plane (6
    coefficients) was named before the rotor drag, when a constant force (2) removed only 4%
    of the explainable discrepancy; with the rotor drag in, the wind added nothing once the
    constant force was in (p = 1), on 3 of 6 seeds. Here, with the whole model in, a named
    effect that adds nothing significant (HAC Wald, ``p >= alpha``) once an untried
    alternative with fewer coefficients on its equations is in gives way to it, when the
    alternative passes every rule in its place and reads plausibly. ``spec`` is updated in
    place; the effect that gave way goes to ``rejected`` with the reason.
    """
    out = list(named)
    for i, ev in enumerate(out):
        base = {k: v for k, v in spec.items() if k != ev.name}
        for g in groups:
            alt = last.get(g.name)
            if g.name in spec or alt is None or alt.dof >= ev.dof:
                continue
            if not set(g.effect_equations) & set(ev.equations):
                continue
            with_alt = dict(base, **{g.name: _seed(groups, g.name)})
            both = dict(with_alt, **{ev.name: spec[ev.name]})
            w, k, *_ = _statistics(prob, {ev.name}, with_alt, both, _equations_of(prob, ev), cv)
            p = float(chi2_sf(w, max(k, 1))) if k else 1.0
            if p < rules.alpha:
                continue
            current, _ = find(prob, base, rules)
            saturated = dict({h.name: h.settings[0] for h in groups}, **base)
            new = evaluate(prob, g, base, current, rules, cv, saturated)
            last[g.name] = new
            if new.reason:
                continue
            physical, why = judge(new, base) if judge is not None else ({}, "")
            if why:
                last[g.name] = dataclasses.replace(new, physical=physical, reason=why)
                continue
            reason = (
                f"gave way to {g.name}: adds nothing significant once {g.name} ({new.dof} "
                f"coefficients against {ev.dof}) is in (p = {p:.2g}), with every other named "
                "effect in the model"
            )
            rejected[ev.name] = last[ev.name] = dataclasses.replace(ev, named=False, reason=reason)
            spec.pop(ev.name)
            spec[g.name] = new.setting if new.setting is not None else _seed(groups, g.name)
            rejected.pop(g.name, None)
            out[i] = dataclasses.replace(new, physical=physical, named=True)
            break
    return out


def _setting_of(groups, ev):
    return ev.setting if ev.setting is not None else _seed(groups, ev.name)


def _equations_of(prob, ev):
    return [e - 1 for e in ev.equations if e - 1 < prob.n_eq]


def _prune(prob, spec, named, rules, cv, groups=()):
    """Named groups must carry ``min_share`` of their equations' held-out improvement (a
    group others read through, together with those users)."""
    users = {
        ev.name: {g.name for g in groups if ev.name in g.uses and g.name in spec} for ev in named
    }
    keep, dropped = [], []
    eqs_of = {g.name: g.effect_equations for g in groups}
    for ev in named:
        out = {ev.name} | users[ev.name]
        eqs = sorted({e - 1 for n in out for e in eqs_of.get(n, ev.equations) if e <= prob.n_eq})
        without = {k: v for k, v in spec.items() if k not in out}
        nominal = sum(cv({}, j) for j in eqs)
        full = sum(cv(spec, j) for j in eqs)
        alone = sum(cv(without, j) for j in eqs) - full
        share = alone / (nominal - full) if nominal > full else 0.0
        ev = dataclasses.replace(ev, share=float(share))
        if share < rules.min_share:
            why = (
                f"carries only {100 * share:.1f}% of the held-out improvement of its equations "
                f"(rule: >= {100 * rules.min_share:g}%)"
            )
            dropped.append(dataclasses.replace(ev, named=False, reason=why))
        else:
            keep.append(ev)
    return keep, dropped


def forward_select(prob, groups, rules: Rules, judge: Callable | None = None) -> Selection:
    """Forward group selection over ``groups`` on the rows ``prob`` (see module docstring).

    ``judge(evidence, spec) -> (physical, reason)`` reads a statistically passing candidate
    physically; a non-empty reason rejects it.
    """
    cv = _CV(prob)
    find0, resid0 = find(prob, {}, rules)
    spec, named, last, rejected = {}, [], {}, {}
    current = find0
    while len(named) < rules.max_effects:
        evs = _step(prob, groups, spec, current, rules, cv, judge, last, rejected)
        if evs is None:
            break
        for ev in evs:
            spec[ev.name] = ev.setting if ev.setting is not None else _seed(groups, ev.name)
            named.append(ev)
        current, _ = find(prob, spec, rules)
    named = _parsimony(prob, groups, spec, named, rules, cv, judge, last, rejected)
    named, dropped = _prune(prob, spec, named, rules, cv, groups)
    for ev in dropped:
        spec.pop(ev.name)
        rejected[ev.name] = last[ev.name] = ev
    for ev in named:
        last[ev.name] = ev
    find1, resid1 = find(prob, spec, rules)
    named, structured = _biased(prob, spec, named, rules)
    inseparable = separability(prob, spec, named, groups, rules)
    order = [g.name for g in groups]
    return Selection(
        spec=dict(spec),
        named=tuple(named),
        structured=structured,
        inseparable=inseparable,
        rejected=tuple(rejected[n] for n in order if n in rejected),
        tested=tuple(last[n] for n in order if n in last),
        find_before=find0,
        find_after=find1,
        resid_before=resid0,
        resid_after=resid1,
    )


def heldout_structure(prob, spec: dict, rules: Rules, eqs) -> dict[int, dict]:
    """Structure test of the held-out (blocked-CV) residual of ``spec`` in ``eqs`` (0-based).

    On the confirmation rows when the rows have them (integral rows: a differentiator's
    coloured error is not structure), with the test :func:`find` uses for those rows.
    Returns ``{j: test}`` for the equations whose held-out residual still holds structure.
    """
    rows = getattr(prob, "confirm", None) or prob
    ma1 = getattr(rows, "mode", "") == "integral"
    level = rules.confirm_resolution if rows is not prob else rules.resolution
    out = {}
    for j in eqs:
        r = blocked_cv_residual(rows.design(j, spec)[0], rows.b[:, j], rows.folds)
        w = ma1_structure_test(r) if ma1 else whiteness_test(r)
        relative = float(np.sqrt(np.mean(r**2)) / max(rows.scale[j], 1e-300))
        if relative > level and w["p"] < rules.alpha_find / prob.n_eq:
            out[j] = w
    return out


def _biased(prob, spec, named, rules):
    """Named effects whose equations' held-out residual still holds structure: a caveat.

    An effect outside the catalogue that shares an equation with a named one leaves
    structure in that equation's held-out residual, and part of it is absorbed by the named
    effect (measured: a gusting roll torque reads as rate damping d_p = 2.15 for 1.7 1/s).
    Such readings are flagged as possibly biased and those equations stay ``unexplained``.
    """
    eqs = sorted({e - 1 for ev in named for e in ev.equations if e - 1 < prob.n_eq})
    left = heldout_structure(prob, spec, rules, eqs)
    out = []
    for ev in named:
        hit = [j + 1 for j in left if j + 1 in ev.equations]
        if hit:
            ps = ", ".join(f"eq {j} p = {left[j - 1]['p']:.1g}" for j in hit)
            ev = dataclasses.replace(
                ev,
                caveat=(
                    f"reading possibly biased: the held-out residual of eqs {hit} still holds "
                    f"structure after naming it ({ps}); an effect outside the catalogue there "
                    "may be partly absorbed by this one"
                ),
            )
        out.append(ev)
    return out, tuple(j + 1 for j in sorted(left))


#: Why two catalogued effects can make the same column (pairs the selection meets).
_CONFOUNDED_WHY = {
    frozenset({"rotor_drag", "linear_drag"}): (
        "rotor drag (k_rd sum(w_i) v) and linear drag (k v) make the same column when the "
        "rotor speeds barely vary (near hover k_rd sum(w_i) is about constant); more flight "
        "time or less noise separates them (large thrust changes alone did not, at 3% noise)"
    ),
}


def _partial_correlation(base, a, b) -> float:
    """Largest canonical correlation of ``a`` and ``b`` after projecting out ``base``."""

    q = None
    if base.shape[1]:
        q, _ = np.linalg.qr(base / np.sqrt(np.mean(base**2, axis=0) + 1e-300))

    def orth(x):
        r = x if q is None else x - q @ (q.T @ x)
        u, sv, _ = np.linalg.svd(r, full_matrices=False)
        return u[:, sv > sv.max(initial=0.0) * 1e-8]

    qa, qb = orth(a), orth(b)
    if qa.shape[1] == 0 or qb.shape[1] == 0:
        return 0.0
    return float(np.linalg.svd(qa.T @ qb, compute_uv=False).max(initial=0.0))


def separability(prob, spec: dict, named, groups, rules: Rules) -> tuple[dict, ...]:
    """Named effects that this flight cannot tell apart from another catalogued one.

    For a named effect ``e`` and every untested alternative ``a`` sharing an equation, both
    enter one fit: when ``e`` adds nothing significant once ``a`` is in (HAC Wald over the
    shared equations, ``p >= alpha``), the flight measures only their common part, so which
    of the two is "the" effect is not decided by the data. Returned as identifiability
    entries (``{"equation", "effects", "terms", "columns", "correlation", "p", "why"}``).
    """
    out = []
    for ev in named:
        for g in groups:
            shared = sorted(set(ev.equations) & set(g.effect_equations))
            shared = [j - 1 for j in shared if j - 1 < prob.n_eq]
            if g.name in spec or not shared:
                continue
            both = dict(spec, **{g.name: g.settings[0]})
            w_e, k_e, corr = 0.0, 0, 0.0
            for j in shared:
                a, labels = prob.design(j, both)
                in_e = np.array([lab[0] == ev.name for lab in labels])
                in_g = np.array([lab[0] == g.name for lab in labels])
                w, k, *_ = wald_test(a, prob.b[:, j], in_e)
                w_e, k_e = w_e + w, k_e + k
                corr = max(corr, _partial_correlation(a[:, ~in_e & ~in_g], a[:, in_e], a[:, in_g]))
            p = float(chi2_sf(w_e, k_e)) if k_e else 1.0
            if p < rules.alpha:
                continue
            why = _CONFOUNDED_WHY.get(frozenset({ev.name, g.name}), "their columns overlap")
            out.append(
                {
                    "equation": shared[0] + 1,
                    "equations": [j + 1 for j in shared],
                    "effects": [ev.name, g.name],
                    "terms": [ev.name, g.name],
                    "columns": [],
                    "correlation": corr,
                    "p": p,
                    "why": (
                        f"{ev.name} (named) and {g.name} are not separable on this flight: "
                        f"{why}; their columns correlate {corr:.4f} given the rest of the "
                        f"model and {ev.name} adds nothing significant once {g.name} is in "
                        f"(p = {p:.2g}), so the reading is of their common part"
                    ),
                }
            )
    return tuple(out)


def _seed(groups, name):
    return next(g.settings[0] for g in groups if g.name == name)


def rss_with(prob, spec, eqs, override=None) -> float:
    """Total RSS of ``eqs`` for ``spec`` (``override``: ready columns of some effects)."""
    return float(equation_rss(prob, spec, eqs, override).sum())
