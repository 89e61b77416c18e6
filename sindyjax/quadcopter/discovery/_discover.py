"""Find, name and add the effect missing from the paper's model; say what stays unexplained.

The workflow of :func:`discover` (each step in its own module):

1. **Rows** (:mod:`._rows`). The paper's structure (:func:`sindyjax.quadcopter.paper_mask`)
   with its coefficients refitted to the flight (masked STLSQ at threshold 0, i.e. least
   squares on the template), so that a wrong mass or inertia is absorbed by the coefficients
   and is not mistaken for a missing effect. Rows are the logged derivatives when the log has
   them, else the held-input integral form (rows ``x[k+1] - x[k]``). The log's processing is
   diagnosed first (:mod:`sindyjax.discrepancy._processing`): states interpolated onto a
   faster clock go back to their own samples, derivatives contradicted by the states give way
   to the integral rows, and a centred smoothing of the states is put on every column's
   inputs; the report says what it found (``processing``).
2. **Find and name** (:mod:`sindyjax.discrepancy._select`, the generic engine): the
   Durbin-Watson whiteness test per equation (on logged-derivative rows confirmed on the
   held-input integral rows built from the states, see :func:`._select.find`), then forward
   group selection over the catalogue with statistical, practical (held-out) and physical
   rules; candidates with an implausible reading, a setting at its search range's edge or a
   non-causal filter are ``rejected`` with the reason, and the residual they would absorb
   stays ``unexplained``. A lag time constant is polished continuously with a
   profile-likelihood interval (:mod:`._profile`). Where the force equations then keep a
   slowly varying force (most of its energy above the noise floor below 2 Hz: gusts), a
   smooth force below 1 Hz is partialled out of every row as a nuisance and the selection
   runs again, so that it neither hides a drag nor is read into one; those equations stay
   ``unexplained``. Where
   that force also acts through the rotor plane (a wind varying in time, through the rotor
   drag's geometry; an F test in eqs 7-9), the wind's columns times the same cosines are
   partialled out too and the named effects are read on those rows.
3. **Add** (:mod:`._physical`): the chosen effects' terms augment the library and the mask;
   least squares refits the whole model, with HAC standard errors, physical readings,
   vehicle constants and the coefficient pairs the flight cannot separate.
4. **Gap** (:mod:`._gap`): short-horizon open-loop simulation error before and after, on the
   training flight and a held-out flight; **locate** (:mod:`._locate`) the residual in time
   and flight regime.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np
from scipy import special

from ...data import Flight, FlightSet
from ...discrepancy import (
    Group,
    Rules,
    derivative_artefacts,
    forward_select,
    locate,
    lstsq_fit,
    slow_equations,
    unexplained_equations,
)
from ...discrepancy._select import find
from ._catalogue import Effect, catalogue, get_effect
from ._gap import DYNAMIC_STATES, pooled_gap, simulation_gap
from ._physical import (
    excited_states,
    final_fit,
    identifiability,
    judge_candidate,
    model_of,
    offsets,
    physical_summary,
    readings,
    unexcited,
    vehicle_constants,
)
from ._regimes import regimes
from ._report import DiscoveryReport
from ._rows import (
    as_flights,
    check_duration,
    flight_duration,
    flight_rows,
    joined_flight,
    original_clock,
)
from ._signals import Signals

__all__ = ["discover", "simulation_gap"]


def _group(effect: Effect) -> Group:
    return Group(
        name=effect.name,
        effect_equations=effect.effect_equations,
        settings=effect.settings,
        setting_bounds=effect.setting_bounds,
        setting_name=effect.setting_name or "setting",
        uses=effect.uses,
    )


def _testable(pool, flight, validate, rotor_radius):
    """Split the catalogue into testable effects and ``{"name", "reason"}`` of the others."""
    probe = Signals(
        t=np.asarray(flight.t),
        x=np.asarray(flight.x),
        beta=np.asarray(flight.beta),
        u=None if flight.u is None else np.asarray(flight.u),
        rotor_radius=float(rotor_radius),
    )
    not_testable, testable = [], []
    for e in pool:
        why = None
        if e.needs_rotor_speeds and flight.u is None:
            why = "needs rotor speeds u1..u4, not logged"
        elif e.needs_rotor_speeds and validate is not None and validate.u is None:
            why = "the validation flight has no rotor speeds u1..u4"
        elif e.applicable is not None:
            why = e.applicable(probe)
        if why:
            not_testable.append({"name": e.name, "reason": why})
        else:
            testable.append(e)
    return tuple(testable), tuple(not_testable)


def _named_with_coefficients(named, effects, xi, se, spec):
    """Named evidence with the final refit's coefficients and physical readings."""
    offs, out = offsets(effects), []
    phys = readings(effects, spec, xi, se, {ev.name: ev.setting_interval for ev in named})
    for ev in named:
        e = next(x for x in effects if x.name == ev.name)
        coefs = {}
        for i, (tn, q) in enumerate(zip(e.term_names, e.equations, strict=True)):
            for eq in q:
                o = offs[e.name] + i
                coefs[f"{tn} (eq {eq})"] = (float(xi[o, eq - 1]), float(se[o, eq - 1]))
        out.append(dataclasses.replace(ev, coefficients=coefs, physical=phys[e.name]))
    return tuple(out)


def _norm_resid(prob, xi, effects, spec):
    full = [prob.paper] + [
        prob.block(e, spec[e.name]) if e.name in spec else np.zeros((prob.rows, len(e.term_names)))
        for e in effects
    ]
    r = prob.b - np.concatenate(full, axis=1) @ xi
    sd = np.std(prob.b, axis=0)
    return np.sqrt(np.mean(r**2, axis=0)) / np.where(sd > 0, sd, 1.0)


def _sim_inputs(prob, effects, spec):
    parts = [np.asarray(prob.flight.beta)]
    for e in effects:
        if e.n_aux:
            parts.append(prob.aux(e, spec.get(e.name, e.settings[0]), for_simulation=True))
    return np.concatenate(parts, axis=1)


def _gaps(prob, effects, spec, xis, horizon):
    # Only the effects some coefficient set uses are simulated: the others' rows are zero,
    # and their features (and a lag's filter) would be evaluated at every RK4 stage of every
    # window for nothing (on a long log, most of the simulation's time).
    xis = [np.asarray(xi) for xi in xis]
    offs, used, rows = offsets(effects), [], list(range(16))
    for e in effects:
        block = list(range(offs[e.name], offs[e.name] + len(e.term_names)))
        if e.name in spec or any(np.any(xi[block] != 0) for xi in xis):
            used.append(e)
            rows += block
    used = tuple(used)
    xis = [xi[rows] for xi in xis]
    parts = prob.parts
    # A state the flight never moves (round-off) is left out of the gap: on its own scale
    # the simulation's round-off would read as an error as large as the signal.
    x_all = np.asarray(prob.flight.x)
    states = [j for j in DYNAMIC_STATES if excited_states(x_all)[j]] or list(DYNAMIC_STATES)
    if len(parts) == 1:
        z = _sim_inputs(prob, used, spec)
        fl = prob.flight
        first = int(prob.keep[0])
        return simulation_gap(xis, used, fl.x, z, fl.t, horizon, first=first, states=states)
    # Several flights: each simulated on its own, every state on the set's scale, pooled over
    # all windows; the windows' starts on the set's joined clock.
    segments = [(p.flight.x, _sim_inputs(p, used, spec), p.flight.t, int(p.keep[0])) for p in parts]
    try:
        return pooled_gap(xis, used, segments, horizon, states)
    except ValueError as err:
        raise ValueError(
            f"no flight is longer than the gap's horizon ({horizon:g} s) after the burn-in: "
            "pass a shorter horizon."
        ) from err


def _validation(validate, effects, spec, xis, options):
    """Gap and residuals on the held-out flight (``None`` without one)."""
    if validate is None:
        return None, None, {}
    vprob = flight_rows(validate, effects, *options[:3])
    vg, vps, vsims, vlogged, vstarts = _gaps(vprob, effects, spec, xis, options[3])
    traces = {
        "val_sims": vsims,
        "val_logged": vlogged,
        "val_starts": vstarts,
        "val_t": np.asarray(vprob.flight.t),
        "val_per_state": vps,
    }
    resid = {
        "before": _norm_resid(vprob, xis[0], effects, {}),
        "after": _norm_resid(vprob, xis[1], effects, spec),
    }
    return {"gap_before": float(vg[0]), "gap_after": float(vg[1])}, resid, traces


def _locations(prob, flight, equations, sel):
    dt = float(np.median(np.diff(flight.t)))
    window = max(3, int(round(0.05 / dt)))
    reg = regimes(flight, prob.keep)
    location, smooths = {}, {}
    for eq in equations:
        j = eq - 1
        noise = sel.find_before[j]["noise_var"]
        loc, smooth, level = locate(prob.t_rows, sel.resid_before[:, j], noise, reg, window)
        location[eq], smooths[eq] = loc, (smooth, level)
    return location, smooths


def _notes(sel, prob, slow=None) -> tuple[str, ...]:
    notes = []
    for ev in sel.rejected:
        if "not causal" in ev.reason:
            how = "logged dx" if prob.mode == "derivatives" else "the rows"
            notes.append(
                f"{ev.name} was not named: the lag-like residual in eqs {list(ev.equations)} "
                f"is non-causal, an artefact of how {how} were differentiated (smoothing "
                "spreads each held-input step over both sides); compare with integral rows "
                "(use_derivatives=False)."
            )
    unconfirmed = [
        j + 1
        for j, w in enumerate(sel.find_before)
        if w.get("derivative_flagged") and not w["flagged"]
    ]
    if unconfirmed:
        notes.append(
            f"eqs {unconfirmed} disagree on the logged dx but not on the held-input integral "
            "rows built from the states: an artefact of how dx was computed (differentiator "
            "error, quantisation, timing), not counted as a discrepancy."
        )
    if slow:
        eqs = sorted(slow["shares"])
        shares = ", ".join(f"eq {j}: {100 * slow['shares'][j]:.0f}%" for j in eqs)
        notes.append(
            f"eqs {eqs} keep a slowly varying force that no catalogued effect describes "
            f"({shares} of the residual's energy above its noise floor below {_SLOW_HZ:g} Hz "
            "after the effects named first): the signature of a wind that varies in time "
            "(gusts) on the drag, or of a force outside the model. It stays unexplained; the "
            "effects were selected and "
            f"read again with a smooth force below {_NUISANCE_HZ:g} Hz ({slow['functions']} "
            "functions) partialled out of every equation as a nuisance, so that it neither "
            "hides them nor is read into them."
        )
        test = slow.get("rotor_plane")
        if test and "skipped" in test:
            notes.append(
                "Whether the slowly varying force also acts through the rotor plane (a wind "
                "varying in time, through the rotor drag's geometry) was not tested: its "
                f"nuisance would hold {test['skipped']:.3g} elements (limit "
                f"{_WIDE_ELEMENTS:.3g}); a drag read here may hold part of the gusts. Split the "
                "log into flights of a few minutes to have it tested."
            )
        elif test:
            head = (
                f"The slowly varying force also acts through the rotor plane (eq "
                f"{test['equation']}: F = {test['F']:.3g} on {test['functions']} more functions, "
                f"p = {test['p']:.2g}): a wind that varies in time, reaching the forces through "
                "the rotor drag's geometry. "
            )
            tail = (
                "Every reading is taken with the wind's columns times the same cosines "
                "partialled out as well, so a drag is read from the velocity above "
                f"{_NUISANCE_HZ:g} Hz only; its standard error says how much of that this flight "
                "holds."
            )
            notes.append(head + tail)
    return tuple(notes)


#: Below this frequency a force residual counts as slowly varying (gusts, not noise).
_SLOW_HZ = 2.0
#: The nuisance partialled out when a slowly varying force is found: cosines up to this.
_NUISANCE_HZ = 1.0


def _slow_force(sel, prob) -> dict[int, float]:
    """``{eq: share}`` of the unexplained force equations (7-9) whose residual after the
    named effects has at least half its energy above the noise floor below ``_SLOW_HZ``
    (:func:`sindyjax.discrepancy.slow_equations`)."""
    eqs = [eq for eq in unexplained_equations(sel, 12) if eq in (7, 8, 9)]
    segments = [p.rows for p in prob.parts]
    return slow_equations(sel.resid_after, prob.t_rows, segments, eqs, _SLOW_HZ)


def _gust_through_rotor_plane(prob, sel, testable, rules):
    """``(rows, sel, test)``: the rows and selection to read the effects on, after checking
    whether the slowly varying force also acts through the rotor plane (``test`` is
    ``None`` when it was not checked or does not).

    A wind that varies in time reaches the force equations through the rotor drag's
    geometry, ``k sum(u) (g - n (n.g))``: besides a smooth force it leaves the tilt times a
    smooth function in the vertical force (eq 9). A smooth force per equation does not
    describe that part, and a drag named next to it reads some of it: on gusts of 1-1.5 m/s
    RMS the rotor drag came out 13-35% low, at 6-9 of its standard errors. So the wind's
    columns times the nuisance's cosines are tested as a group in each of eqs 7-9 (F test of
    the residual sums with and without them, Frisch-Waugh-Lovell, Bonferroni over the
    three). Where they are significant, every named effect is read on the rows with them
    partialled out too: a drag from the velocity above the nuisance's band only, with the
    standard error of that. (Keeping the narrower fit's readings where the two agree by a
    Hausman test was tried: the wider fit is too imprecise for the test to see a bias of
    7-8 standard errors of the narrower one, measured at 0.5 m/s.)
    """
    wind = next((e for e in testable if e.name == "wind"), None)
    if wind is None or prob.slow is None:
        return prob, sel, None
    size = prob.rows * _nuisance_dims(prob) * (1 + len(wind.term_names))
    if size > _WIDE_ELEMENTS:
        return prob, sel, {"skipped": size}
    wide = prob.widened(_NUISANCE_HZ, wind)
    dims = _nuisance_dims(wide)
    added = dims - _nuisance_dims(prob)
    best = None
    for j in (6, 7, 8) if added > 0 else ():
        design = prob.design(j, sel.spec)[0]
        rss0 = float(np.sum(lstsq_fit(design, prob.b[:, j])[1] ** 2))
        rss1 = float(np.sum(lstsq_fit(wide.design(j, sel.spec)[0], wide.b[:, j])[1] ** 2))
        dof = prob.rows - design.shape[1] - dims
        if dof < 1 or rss1 <= 0:
            continue
        f = (rss0 - rss1) / added / (rss1 / dof)
        p = float(special.fdtrc(added, dof, max(f, 0.0)))
        if best is None or p < best["p"]:
            best = {"equation": j + 1, "F": float(f), "p": p, "functions": added}
    if best is None or best["p"] >= rules.alpha / 3:
        return prob, sel, None
    xi, se, _ = final_fit(wide, sel.spec, testable)
    return wide, _read_again(wide, sel, testable, xi, se), best


#: The most elements (rows x functions) of the rotor-plane nuisance that is built (1.6 GB).
_WIDE_ELEMENTS = 2 * 10**8


def _nuisance_dims(rows) -> int:
    """The dimension of the nuisance partialled out of ``rows`` (a set counts its flights')."""
    slow = rows.slow
    return 0 if slow is None else int(slow) if np.isscalar(slow) else int(slow.shape[1])


def _read_again(prob, sel, testable, xi, se):
    """``sel`` with its named effects' readings taken from the fit ``(xi, se)`` on ``prob``."""
    intervals = {ev.name: ev.setting_interval for ev in sel.named}
    every = readings(testable, sel.spec, xi, se, intervals)
    named = tuple(dataclasses.replace(ev, physical=every[ev.name]) for ev in sel.named)
    return dataclasses.replace(sel, named=named)


def _original_clocks(flights):
    """Each flight on its states' original clock (:func:`original_clock`), and the
    processing entries (one, naming the flights, when several were interpolated)."""
    out, entries = [], []
    for i, f in enumerate(flights):
        f, entry = original_clock(f)
        out.append(f)
        if entry is not None:
            entries.append((i, entry))
    if len(flights) > 1 and entries:
        first = dict(entries[0][1])
        first["evidence"] = f"flights {[i for i, _ in entries]}: " + first["evidence"]
        return out, [first]
    return out, [e for _, e in entries]


def _check_options(horizon, rotor_radius, burn_in):
    if not burn_in >= 0:
        raise ValueError(f"burn_in must be non-negative; got {burn_in}.")
    if not horizon > 0 or not rotor_radius > 0:
        raise ValueError("horizon and rotor_radius must be positive.")


def _pool(effects):
    pool = catalogue() if effects is None else tuple(get_effect(e) for e in effects)
    names = [e.name for e in pool]
    if len(set(names)) != len(names):
        raise ValueError(f"effects contains a name twice: {names}.")
    for e in pool:
        if max(e.effect_equations) > 12:
            raise ValueError(
                f"effect {e.name!r} enters equation {max(e.effect_equations)} but the quadcopter "
                "has 12 (equations are 1-based, x1'..x12')."
            )
    return pool


def discover(
    flight: Flight | FlightSet | Sequence[Flight | str | os.PathLike] | str | os.PathLike,
    validate: Flight | FlightSet | Sequence[Flight | str | os.PathLike] | str | None = None,
    *,
    effects: Sequence[str | Effect] | None = None,
    use_derivatives: bool = True,
    alpha: float = 1e-4,
    alpha_find: float = 1e-3,
    min_explained: float = 0.25,
    min_gain: float = 0.03,
    min_share: float = 0.1,
    min_explainable: float = 0.5,
    min_size: float = 0.01,
    resolution: float | None = None,
    horizon: float = 0.25,
    rotor_radius: float = 0.033,
    max_effects: int = 4,
    burn_in: float = 0.1,
    pairs: bool = False,
) -> DiscoveryReport:
    """Find where the paper's model and a flight disagree, name the missing effect, add it.

    See the module docstring and :mod:`sindyjax.discrepancy._select` for the rules. It
    rather says "unexplained" than name an effect whose reading is not physical.

    Args:
        flight: the training flight (a :class:`~sindyjax.Flight` or a log path), or several
            flights of one vehicle (a list, a batched flight or a
            :class:`~sindyjax.FlightSet`): each flight's rows, filters, smoother, burn-in and
            gap windows are its own, never across two flights; together they must cover
            :data:`~._rows.MIN_DURATION` (4 s). Derivatives ``dx`` are used when every flight
            has them (and ``use_derivatives``); otherwise the held-input integral form. Rotor
            speeds ``u`` are optional; effects that need them are then reported as not
            testable.
        validate: optional held-out flight(s) of the same vehicle: the gap before/after is
            also measured there, with the models fitted on ``flight``.
        effects: the catalogue to select from (names or :class:`Effect`), default every
            registered effect (:func:`catalogue`).
        use_derivatives: set ``False`` to ignore logged derivatives (integral rows).
        alpha: significance level of each effect's HAC Wald test.
        alpha_find: family-wise level of the per-equation whiteness test (Bonferroni over 12).
        min_explained: share of the excess residual energy an effect must explain in the
            disagreeing equations it enters.
        min_gain: materiality on the noise's scale: least relative drop of the held-out
            (blocked CV) error of its equations (or ``min_size``).
        min_share: least share of its equations' held-out improvement a named effect carries.
        min_explainable: least share of the explainable held-out discrepancy (the nominal
            model's CV error minus the saturated model's) an effect removes.
        min_size: materiality on the signal's scale: least held-out RMS an effect removes,
            relative to its equations' signal RMS (or ``min_gain``).
        resolution: residuals below this fraction of the target's RMS are not a discrepancy
            and effects explaining less are not named. Default: 1e-4 for derivative rows
            (round-off and simulation error), 1e-3 for integral rows (their quadrature error
            on a noise-free 5 ms log is 5e-4 of the signal in eqs 7-9, measured).
        horizon: simulation window of the gap in s.
        rotor_radius: rotor radius in m for the ground effect (ground plane at ``z = 0``).
        max_effects: at most this many effects are named.
        burn_in: seconds at the start of each flight left out of every regression and of the
            gap (the rotors' state at switch-on is unknown).
        pairs: when no single candidate passes, also try pairs sharing an equation (effects
            that only explain together), at the family-wise level ``alpha / pairs searched``.
            Off by default: the catalogue's candidates are validated one at a time, and a wind
            on the rotor drag, the case of two effects that only explain together, is its own
            candidate (``wind``).

    Returns:
        A :class:`DiscoveryReport`.

    Raises:
        ValueError: for a flight that is not a quadcopter flight (x (m, 12), beta (m, 4)),
            has NaN/inf values or non-increasing times; flights covering less than 4 s
            together, or sampled at different rates; an unknown effect name; a validation
            flight missing signals the training flight has; bad options.
    """
    flights, resampled = _original_clocks(as_flights(flight, "flight"))
    check_duration(flights, "flight")
    if validate is not None:
        validate, _ = _original_clocks(as_flights(validate, "validate"))
    _check_options(horizon, rotor_radius, burn_in)
    joined = joined_flight(flights)
    probe_validate = None if validate is None else joined_flight(validate)
    testable, not_testable = _testable(_pool(effects), joined, probe_validate, rotor_radius)
    prob = flight_rows(flights, testable, rotor_radius, use_derivatives, burn_in)
    confirm_resolution = 1e-3 if resolution is None else resolution
    if resolution is None:
        resolution = 1e-4 if prob.mode == "derivatives" else 1e-3
    rules = Rules(
        alpha=alpha,
        alpha_find=alpha_find,
        min_explained=min_explained,
        min_gain=min_gain,
        min_share=min_share,
        resolution=resolution,
        max_effects=max_effects,
        confirm_resolution=confirm_resolution,
        min_explainable=min_explainable,
        min_size=min_size,
        pairs=pairs,
    )
    prob, rules, processing = _states_decide(
        prob, flights, testable, rules, options_rows=(rotor_radius, burn_in)
    )
    groups = [_group(e) for e in testable]
    judge = lambda ev, spec: judge_candidate(prob, testable, ev, spec)  # noqa: E731
    sel = forward_select(prob, groups, rules, judge)
    slow = _slow_force(sel, prob)
    if slow:
        # A slowly varying force (gusts) hides real effects next to it and can be read into
        # a wrong one: select again with it partialled out as a nuisance.
        slow = {"shares": slow, "functions": prob.remove_slow(_NUISANCE_HZ)}
        sel = forward_select(prob, groups, rules, judge)
        prob, sel, slow["rotor_plane"] = _gust_through_rotor_plane(prob, sel, testable, rules)
    options = (rotor_radius, use_derivatives, burn_in, horizon)
    processing = resampled + processing
    return _report(prob, sel, testable, not_testable, validate, rules, options, processing, slow)


def _states_decide(prob, flights, testable, rules, options_rows):
    """The rows the selection runs on, and what the log's processing was found to be.

    Logged derivatives are confirmed on the held-input integral rows built from the states
    (an equation disagrees only if both say so, :func:`sindyjax.discrepancy.forward_select`);
    where the derivatives disagree with the nominal model and the states do not, the
    derivatives carry their differentiator's error, and the selection runs on the integral
    rows instead: no effect is named or read on an artefact. Integral rows that have seen a
    non-causal smoother of the states get the same smoother on every column
    (:func:`sindyjax.discrepancy.estimate_smoothing`).
    """
    rotor_radius, burn_in = options_rows
    processing = []
    if prob.mode == "derivatives":
        # Confirmation on the states: the held-input integral rows (derivative-free, so free of
        # the differentiator's coloured error) must flag an equation too (see _select.find).
        prob.confirm = flight_rows(flights, testable, rotor_radius, False, burn_in)
        artefacts = derivative_artefacts(find(prob, {}, rules)[0])
        if artefacts:
            processing.append(
                {
                    "kind": "derivative processing",
                    "equations": artefacts,
                    "evidence": f"eqs {artefacts} disagree with the nominal model on the logged "
                    "dx but not on the held-input integral rows built from the states",
                    "action": "the states decide: effects are selected and read on the "
                    "integral rows",
                }
            )
            prob = prob.confirm
            rules = dataclasses.replace(rules, resolution=rules.confirm_resolution)
    rows = getattr(prob, "confirm", None) or prob
    if rows.smoothing > 1:
        ms = 1e3 * rows.smoothing * float(np.median(np.diff(flights[0].t)))
        processing.append(
            {
                "kind": "non-causal smoothing",
                "window": int(rows.smoothing),
                "evidence": f"a centred moving mean over {rows.smoothing} samples ({ms:.3g} ms) "
                f"on every column raises the rows' log-likelihood by {rows.smoothing_gain:.4g} "
                "(a causal plant cannot respond before its inputs step: the states were "
                "smoothed)",
                "action": "the same smoother is applied to every nominal and candidate column",
            }
        )
    return prob, rules, processing


def _report(prob, sel, testable, not_testable, validate, rules, options, processing=(), slow=None):
    """Steps 3-4: refit, readings, identifiability, gaps, location; the report."""
    spec = sel.spec
    xi_nom, se_nom, _ = final_fit(prob, {}, testable)
    xi_fin, se_fin, corr = final_fit(prob, spec, testable)
    named = _named_with_coefficients(sel.named, testable, xi_fin, se_fin, spec)
    idents = identifiability(corr, xi_fin, se_fin, testable, spec) + sel.inseparable
    idents += unexcited(prob.b, prob.mask)
    final_constants = vehicle_constants(xi_fin, se_fin)
    physical = physical_summary(final_constants, idents, {e.name: e.physical for e in named})
    equations = sorted(
        {j + 1 for j in range(12) if sel.find_before[j]["flagged"]}
        | {q for ev in named for q in ev.equations}
    )
    gaps, per_state, sims, logged, starts = _gaps(
        prob, testable, spec, [xi_nom, xi_fin], options[-1]
    )
    validation, val_resid, val_traces = _validation(
        validate, testable, spec, [xi_nom, xi_fin], options
    )
    location, smooths = _locations(prob, prob.flight, equations, sel)
    traces = {
        "t": prob.t_rows,
        "resid_before": sel.resid_before,
        "resid_after": sel.resid_after,
        "smooth": smooths,
        "sims": sims,
        "logged": logged,
        "starts": starts,
        "sim_t": np.asarray(prob.flight.t),
        "per_state": per_state,
        "horizon": options[-1],
        **val_traces,
    }
    named_names = {e.name for e in named}
    tested = tuple(next((n for n in named if n.name == t.name), t) for t in sel.tested)
    return DiscoveryReport(
        discrepancy=bool(equations),
        equations=equations,
        effects=named,
        tested=tested,
        rejected=tuple(r for r in sel.rejected if r.name not in named_names),
        not_testable=not_testable,
        unexplained=sorted(
            set(unexplained_equations(sel, 12)) | set((slow or {}).get("shares", ()))
        ),
        notes=_notes(sel, prob, slow),
        identifiability=idents,
        physical=physical,
        gap_before=float(gaps[0]),
        gap_after=float(gaps[1]),
        validation=validation,
        residual_before=_norm_resid(prob, xi_nom, testable, {}),
        residual_after=_norm_resid(prob, xi_fin, testable, spec),
        validation_residual=val_resid,
        find_before=sel.find_before,
        find_after=sel.find_after,
        location=location,
        nominal=vehicle_constants(xi_nom, se_nom),
        nominal_model=model_of(xi_nom, testable, {}),
        model=model_of(xi_fin, testable, spec),
        mode=prob.mode,
        settings=dict(spec),
        rules=dataclasses.asdict(rules),
        traces=traces,
        _effects=testable,
        _rotor_radius=float(options[0]),
        processing=tuple(processing),
        flights=_flights_info(prob),
    )


def _flights_info(prob) -> tuple[dict, ...]:
    """``{"samples", "duration_s", "start_s"}`` of each training flight (joined clock)."""
    out, start = [], 0
    t = np.asarray(prob.flight.t)
    for part in prob.parts:
        m = int(part.flight.t.shape[0])
        out.append(
            {
                "samples": m,
                "duration_s": flight_duration(part.flight),
                "start_s": float(t[start]),
            }
        )
        start += m
    return tuple(out)
