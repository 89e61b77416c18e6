"""Find, name and add the effect missing from the paper's model.

The workflow of :func:`discover`:

1. **Nominal model.** The paper's structure (:func:`sindyjax.quadcopter.paper_mask`) with its
   coefficients refitted to the flight (masked STLSQ at threshold 0, i.e. least squares on the
   template), so that a wrong mass or inertia is absorbed by the coefficients and is not
   mistaken for a missing effect.
2. **Find.** Per equation, the residual of the nominal model over time. The regression rows
   are the logged derivatives when the log has them, else the held-input integral form
   (:func:`sindyjax.data.integral_regression`, rows ``x[k+1] - x[k]``). Decision: the
   Durbin-Watson / von Neumann whiteness test (:func:`whiteness_test`). Measurement noise is
   white, so the noise floor is read off the data as half the mean squared first difference of
   the residual; a missing physical effect is smooth in time and adds low-frequency power,
   pulling ``DW = sum(diff r^2) / sum(r^2)`` below 2 (its null standard deviation is
   ``sqrt(4/m)``). An equation disagrees when the one-sided p-value is below
   ``alpha_find / 12`` (Bonferroni). Where: the smoothed residual above three times its noise
   level marks the located time segments; the share of the excess residual energy that falls
   into a flight regime (near the ground, at speed, at high yaw rate, at high roll/pitch rate,
   at fast input changes) divided by the share of time spent there is the regime's enrichment.
3. **Name.** Every testable effect of the catalogue (:mod:`._catalogue`) is a group of
   candidate terms. Forward group selection: at each step each remaining effect (at the best
   value of its profiled setting, if any) is added to the current model and judged by
   (a) a Newey-West HAC Wald test of its group (robust to coloured residuals), summed over its
   equations: ``p < alpha``; (b) the Schwarz-penalised evidence ``W - k ln(r)`` (``k`` its
   number of coefficients, plus one per profiled setting; ``> 0``: the effect pays for itself);
   (c) held-out improvement: blocked, interleaved 5-fold cross-validation (0.1 s blocks) must
   lower the prediction error; (d) in the equations that currently disagree, it must explain at
   least ``min_explained`` of the residual energy above the noise floor (so that the nearest
   effect is not named for a disturbance it does not explain). The passing effect with the
   largest evidence is added; repeat until none passes.
4. **Add.** The chosen effects' terms augment the library and the mask; masked STLSQ refits the
   whole model. Coefficient uncertainty: HAC standard errors. :meth:`DiscoveryReport.refine`
   then polishes the augmented model by trajectory matching (:func:`sindyjax.refine`), keeping
   its structure.
5. **Gap.** The gap is the short-horizon open-loop simulation error: from the logged state at
   the start of every window of ``horizon`` seconds, the model is simulated under the logged
   (held) inputs; the error of the dynamic states x7..x12, each divided by its standard
   deviation over the flight, is averaged in the root-mean-square sense over windows, samples
   and states. 1.0 means "as large as the signal"; 0 is a perfect model. Reported on the
   training flight and on a held-out flight, before (nominal) and after (augmented), together
   with the per-equation normalised residual (RMS residual / std of the regression target).
6. **Honest negatives.** An equation that still disagrees after the selection is reported as
   ``unexplained``; no effect is named for it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from ..data._flight import Flight
from ..identification._library import Library
from ..model._model import SINDyModel
from ..quadcopter._library import PAPER_NAMES, STATE_NAMES, paper_mask, paper_theta
from ._catalogue import Effect, Nominal, Signals, catalogue, get_effect
from ._stats import (
    blocked_cv_rss,
    cv_folds,
    hac_covariance,
    lstsq_fit,
    wald_test,
    whiteness_test,
)

__all__ = [
    "discover",
    "DiscoveryReport",
    "EffectEvidence",
    "simulation_gap",
    "find_and_name",
    "RowsDiscovery",
]

_DYNAMIC = tuple(range(6, 12))  # 0-based x7..x12


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------


def _as_flight(flight, what: str) -> Flight:
    if isinstance(flight, (str, os.PathLike)):
        from ..data._logs import load_flight

        flight = load_flight(flight)
    if not isinstance(flight, Flight):
        raise ValueError(
            f"{what} must be a sindyjax.Flight or the path of a flight log (CSV/NPZ); got "
            f"{type(flight).__name__}."
        )
    t = np.asarray(flight.t, float)
    x = np.asarray(flight.x, float)
    beta = np.asarray(flight.beta, float)
    if t.ndim != 1:
        raise ValueError(
            f"{what} must be one flight (t of shape (m,)); got t of shape {t.shape}. Index a "
            "batch with flight[i]."
        )
    m = t.shape[0]
    if x.shape != (m, 12) or beta.shape != (m, 4):
        raise ValueError(
            f"{what}: the discrepancy workflow is for the paper's quadcopter: x must be (m, 12) "
            f"and beta (m, 4) with m = {m}; got {x.shape} and {beta.shape}."
        )
    if m < 200:
        raise ValueError(
            f"{what} has {m} samples; the statistical tests need at least 200 (1 s at 200 Hz)."
        )
    if not np.all(np.diff(t) > 0):
        raise ValueError(f"{what}: sample times t must be strictly increasing.")
    u = None if flight.u is None else np.asarray(flight.u, float)
    dx = None if flight.dx is None else np.asarray(flight.dx, float)
    if u is not None and u.shape != (m, 4):
        raise ValueError(f"{what}: rotor speeds u must be (m, 4) = ({m}, 4); got {u.shape}.")
    if dx is not None and dx.shape != (m, 12):
        raise ValueError(f"{what}: derivatives dx must be (m, 12) = ({m}, 12); got {dx.shape}.")
    for name, a in (("t", t), ("x", x), ("beta", beta), ("u", u), ("dx", dx)):
        if a is not None and not np.all(np.isfinite(a)):
            raise ValueError(
                f"{what}: {name} contains NaN or inf; remove or repair those samples first."
            )
    return Flight(t, x, beta, u, dx)


# --------------------------------------------------------------------------------------------
# the regression problem: paper columns, effect columns, targets
# --------------------------------------------------------------------------------------------


_COLUMN_FNS: dict = {}
_BLOCK_FNS: dict = {}


def _block_features(effect: Effect):
    """``features(x, z)`` of one effect, z = [beta, aux]; one object per effect, so that the
    jitted integral regression compiles once per effect and flight length."""
    fn = _BLOCK_FNS.get(effect)
    if fn is None:

        def fn(x, z):
            return jax.vmap(effect.terms)(x, z[:, :4], z[:, 4:])

        _BLOCK_FNS[effect] = fn
    return fn


def _effect_columns(effect: Effect, x, beta, aux):
    fn = _COLUMN_FNS.get(effect)
    if fn is None:
        fn = _COLUMN_FNS[effect] = jax.jit(jax.vmap(effect.terms))
    return fn(x, beta, aux)


class _Problem:
    """Regression rows of one flight for the paper's library and every effect's terms."""

    def __init__(self, flight: Flight, effects, rotor_radius, use_derivatives, burn_in=0.0):
        self.flight = flight
        self.mode = "derivatives" if (flight.dx is not None and use_derivatives) else "integral"
        self.signals = Signals(
            t=np.asarray(flight.t),
            x=np.asarray(flight.x),
            beta=np.asarray(flight.beta),
            u=None if flight.u is None else np.asarray(flight.u),
            rotor_radius=float(rotor_radius),
            interval_average=self.mode == "integral",
        )
        # Within a simulated interval the held input should be the interval mean of the
        # produced signal (what the plant integrates), whatever the regression rows are.
        self.sim_signals = dataclasses.replace(
            self.signals, interval_average=True, for_simulation=True
        )
        self.effects = tuple(effects)
        self._blocks = {}
        paper, b = self._regress(paper_theta)
        t = np.asarray(flight.t)[: b.shape[0]]
        self.keep = np.flatnonzero(t >= t[0] + burn_in)
        if self.keep.size < 100:
            raise ValueError(
                f"burn_in = {burn_in} s leaves {self.keep.size} regression rows; at least 100 "
                "are needed."
            )
        self.paper, self.b = paper[self.keep], b[self.keep]
        self.t_rows = t[self.keep]
        self.rows = self.b.shape[0]
        self.folds = cv_folds(self.rows)

    def _regress(self, features):
        fl = self.flight
        if self.mode == "derivatives":
            a = features(jnp.asarray(fl.x), jnp.asarray(fl.beta))
            return np.asarray(a), np.asarray(fl.dx)
        from ..data import integral_regression

        a, b = integral_regression(Flight(fl.t, fl.x, fl.beta), features, form="difference")
        return np.asarray(a), np.asarray(b)

    def aux(self, effect: Effect, setting, for_simulation=False):
        sig = self.sim_signals if for_simulation else self.signals
        if effect.aux is None:
            return np.zeros((self.signals.t.shape[0], 0))
        a = np.asarray(effect.aux(sig, setting), float)
        if a.shape != (sig.t.shape[0], effect.n_aux):
            raise ValueError(
                f"effect {effect.name!r}: aux must return (m, n_aux) = ({sig.t.shape[0]}, "
                f"{effect.n_aux}); got {a.shape}."
            )
        return a

    def block(self, effect: Effect, setting) -> np.ndarray:
        key = (effect.name, setting)
        if key not in self._blocks:
            aux = self.aux(effect, setting)
            fl = self.flight
            z = np.concatenate([np.asarray(fl.beta), aux], axis=1)
            features = _block_features(effect)
            if self.mode == "derivatives":
                a = np.asarray(
                    _effect_columns(effect, jnp.asarray(fl.x), jnp.asarray(fl.beta), aux)
                )
            else:
                from ..data import integral_regression

                rows = integral_regression(
                    Flight(fl.t, fl.x, jnp.asarray(z)), features, form="difference"
                )
                a = np.asarray(rows[0])
            a = a[self.keep]
            k = len(effect.term_names)
            if a.shape != (self.rows, k):
                raise ValueError(
                    f"effect {effect.name!r}: terms must return {k} values per sample (one per "
                    f"term name); got {a.shape[1:]}."
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"effect {effect.name!r}: its terms are NaN or inf on this log.")
            self._blocks[key] = a
        return self._blocks[key]

    def design(self, eq: int, spec: dict):
        """Columns of equation ``eq`` (0-based) for a model ``{effect name: setting}``.

        Returns ``(A, labels)`` with labels ``("paper", index)`` or ``(effect, term index)``.
        """
        mask = paper_mask()
        cols = [self.paper[:, mask[:, eq]]]
        labels = [("paper", int(i)) for i in np.flatnonzero(mask[:, eq])]
        for eff in self.effects:
            if eff.name not in spec:
                continue
            idx = [i for i, q in enumerate(eff.equations) if eq + 1 in q]
            if idx:
                cols.append(self.block(eff, spec[eff.name])[:, idx])
                labels += [(eff.name, i) for i in idx]
        return np.concatenate(cols, axis=1), labels


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class EffectEvidence:
    """The evidence for one catalogued effect (named or not).

    Attributes:
        name: catalogue name.
        equations: 1-based equations its terms enter.
        named: whether the selection named it.
        wald: summed HAC Wald statistic of its group when added to the model of its step.
        dof: degrees of freedom of ``wald`` (plus one per profiled setting).
        p_value: chi-square tail of ``wald``.
        evidence: Schwarz-penalised evidence ``wald - dof ln(rows)`` (> 0 pays for itself).
        cv_gain: relative drop of the held-out (blocked CV) error, ``1 - CV_with / CV_without``.
        explained: share of the residual energy above the noise floor, in the disagreeing
            equations it enters, that it removes (``nan`` when none of them disagrees).
        setting: profiled setting (e.g. the motor time constant in s), or ``None``.
        setting_interval: 95% profile-likelihood interval of the setting, or ``None``.
        coefficients: ``{"term (eq j)": (value, std)}`` of the final refit (named effects).
        physical: ``{quantity: (value, std, unit)}`` (named effects).
        reason: why it was not named (empty when named).
    """

    name: str
    equations: list[int]
    named: bool = False
    wald: float = 0.0
    dof: int = 0
    p_value: float = 1.0
    evidence: float = -math.inf
    cv_gain: float = 0.0
    explained: float = math.nan
    setting: float | None = None
    setting_interval: tuple[float, float] | None = None
    coefficients: dict = dataclasses.field(default_factory=dict)
    physical: dict = dataclasses.field(default_factory=dict)
    reason: str = ""

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {
            "name": self.name,
            "equations": list(self.equations),
            "coefficients": {k: float(v[0]) for k, v in self.coefficients.items()},
            "coefficient_std": {k: _num(v[1]) for k, v in self.coefficients.items()},
            "physical": {
                k: {"value": _num(v[0]), "std": _num(v[1]), "unit": v[2]}
                for k, v in self.physical.items()
            },
            "evidence": _num(self.evidence),
            "wald": _num(self.wald),
            "dof": int(self.dof),
            "p_value": _num(self.p_value),
            "cv_gain": _num(self.cv_gain),
            "explained": _num(self.explained),
            "setting": _num(self.setting) if self.setting is not None else None,
            "setting_interval": None
            if self.setting_interval is None
            else [_num(v) for v in self.setting_interval],
            "named": bool(self.named),
            "reason": self.reason,
        }


def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclasses.dataclass
class DiscoveryReport:
    """What :func:`discover` found, named and added.

    Attributes:
        discrepancy: the nominal model disagrees with the data (an equation fails the
            whiteness test or an effect was named).
        equations: 1-based equations where the nominal model disagrees.
        effects: the named effects (:class:`EffectEvidence`), in selection order.
        tested: evidence for every testable effect at its last test (named ones included).
        not_testable: ``[{"name", "reason"}]`` effects that this log cannot test (e.g. the
            rotor gyroscopic effect without rotor speeds).
        unexplained: 1-based equations that still disagree after adding the named effects.
        gap_before, gap_after: the gap (see module docstring) of the nominal and the augmented
            model on the training flight.
        validation: ``{"gap_before", "gap_after"}`` on the held-out flight, or ``None``.
        residual_before, residual_after: per-equation normalised residual (12,) on the
            training flight (RMS residual / std of the regression target).
        validation_residual: ``{"before", "after"}`` per-equation on the held-out flight.
        find_before, find_after: per-equation whiteness statistics (:func:`whiteness_test`).
        location: per disagreeing equation: located time segments, time share, regime
            enrichments and the dominant regime.
        nominal: vehicle constants read off the nominal refit.
        nominal_model, model: the nominal and augmented :class:`~sindyjax.SINDyModel`; their
            inputs are :meth:`model_inputs` of a flight.
        mode: ``"derivatives"`` (logged dx) or ``"integral"`` (held-input integral rows).
        settings: ``{effect: setting}`` of the augmented model.
        traces: arrays for the figures (time, residuals, smoothed residuals, simulations).
    """

    discrepancy: bool
    equations: list[int]
    effects: list[EffectEvidence]
    tested: list[EffectEvidence]
    not_testable: list[dict]
    unexplained: list[int]
    gap_before: float
    gap_after: float
    validation: dict | None
    residual_before: np.ndarray
    residual_after: np.ndarray
    validation_residual: dict | None
    find_before: list[dict]
    find_after: list[dict]
    location: dict
    nominal: Nominal
    nominal_model: SINDyModel
    model: SINDyModel
    mode: str
    settings: dict
    traces: dict = dataclasses.field(repr=False, default_factory=dict)
    _effects: tuple = dataclasses.field(repr=False, default=())
    _rotor_radius: float = dataclasses.field(repr=False, default=0.033)

    @property
    def named(self) -> list[str]:
        """Names of the named effects."""
        return [e.name for e in self.effects]

    def model_inputs(self, flight: Flight) -> np.ndarray:
        """The held input signals ``(m, p)`` of :attr:`model` for a flight (beta, then aux).

        Aux signals are the interval means used by the gap's simulation, so
        ``model.simulate(x0, flight.t, report.model_inputs(flight))`` reproduces it.
        """
        flight = _as_flight(flight, "flight")
        sig = Signals(
            np.asarray(flight.t),
            np.asarray(flight.x),
            np.asarray(flight.beta),
            None if flight.u is None else np.asarray(flight.u),
            self._rotor_radius,
            interval_average=True,
            for_simulation=True,
        )
        parts = [sig.beta]
        for e in self._effects:
            if e.name in self.settings and e.aux is not None:
                parts.append(np.asarray(e.aux(sig, self.settings[e.name])))
        return np.concatenate(parts, axis=1)

    def refine(self, flight: Flight | str | os.PathLike, **options):
        """Trajectory refinement of the augmented :attr:`model` (step 4's optional polish).

        Runs :func:`sindyjax.refine` (multiple shooting through diffrax, Levenberg-Marquardt) on
        ``flight`` with the model's own held inputs (:meth:`model_inputs`), keeping its
        structure: only the nonzero coefficients are free.

        Args:
            flight: the flight to match (usually the training flight).
            **options: passed to :func:`sindyjax.refine` (``window``, ``max_iter``...).

        Returns:
            The :class:`~sindyjax.model.RefineResult` (``xi``, ``stderr``, ``loss``,
            ``status``); ``SINDyModel(result.xi, report.model.library)`` is the refined model.
        """
        from ..model._refine import refine

        flight = _as_flight(flight, "flight")
        inputs = jnp.asarray(self.model_inputs(flight))
        target = Flight(jnp.asarray(flight.t), jnp.asarray(flight.x), inputs)
        return refine(target, self.model, np.asarray(self.model.xi) != 0, **options)

    def to_dict(self) -> dict:
        """JSON-ready dictionary (the ``sindyjax discover --json`` schema)."""
        return {
            "discrepancy": bool(self.discrepancy),
            "equations": [int(e) for e in self.equations],
            "effects": [e.to_dict() for e in self.effects],
            "unexplained": [int(e) for e in self.unexplained],
            "not_testable": list(self.not_testable),
            "gap_before": _num(self.gap_before),
            "gap_after": _num(self.gap_after),
            "validation": None
            if self.validation is None
            else {k: _num(v) for k, v in self.validation.items()},
            "simulation_error_metric": (
                "per state x1..x12: RMS short-horizon simulation error / std of the state"
            ),
            "gap_metric": (
                "RMS over windows, samples and states x7..x12 of the short-horizon open-loop "
                f"simulation error ({self.traces.get('horizon', float('nan')):.3g} s windows "
                "from the logged state, logged held inputs), each state divided by its standard "
                "deviation over the flight: 1.0 = as large as the signal"
            ),
            "simulation_error": {
                k: [_num(v) for v in self.traces[key][i]]
                for key, pre in (("per_state", "train"), ("val_per_state", "validation"))
                if key in self.traces
                for i, k in ((0, f"{pre}_before"), (1, f"{pre}_after"))
            },
            "residual_before": [_num(v) for v in self.residual_before],
            "residual_after": [_num(v) for v in self.residual_after],
            "validation_residual": None
            if self.validation_residual is None
            else {k: [_num(v) for v in vals] for k, vals in self.validation_residual.items()},
            "tested": [e.to_dict() for e in self.tested],
            "location": self.location,
            "nominal": {
                "mass": self.nominal.mass,
                "inertia": list(self.nominal.inertia),
                "gravity": self.nominal.gravity,
            },
            "mode": self.mode,
        }

    def summary(self) -> str:
        """A printable report: verdict, named effects with physical readings, gaps."""
        lines = []
        if not self.discrepancy:
            lines.append("No discrepancy: the refitted paper model explains the flight to the")
            lines.append("noise floor in every equation; no effect is named.")
        else:
            lines.append(
                "Discrepancy in equation(s) "
                + ", ".join(str(e) for e in self.equations)
                + f" (rows: {self.mode})."
            )
        for eq, loc in self.location.items():
            segs = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in loc["segments"][:4]) or "spread"
            reg = loc.get("dominant_regime") or "no particular regime"
            lines.append(f"  eq {eq}: located at {segs}; {reg}")
        for e in self.effects:
            lines.append(
                f"Named: {e.name} in eqs {e.equations}  (evidence {e.evidence:.1f}, "
                f"p = {e.p_value:.2g}, CV gain {100 * e.cv_gain:.1f}%)"
            )
            for k, (v, s, unit) in e.physical.items():
                sd = f" +- {s:.2g}" if s is not None and np.isfinite(s) else ""
                lines.append(f"    {k} = {v:.4g}{sd} {unit}")
            if e.setting_interval is not None:
                lo, hi = e.setting_interval
                lines.append(f"    setting 95% interval: [{lo:.4g}, {hi:.4g}]")
        if self.unexplained:
            lines.append(
                "Unexplained discrepancy (no catalogued effect explains it) in eq(s) "
                + ", ".join(str(e) for e in self.unexplained)
                + "."
            )
        for nt in self.not_testable:
            lines.append(f"Not testable: {nt['name']} ({nt['reason']}).")
        lines.append(f"Gap (training):   {self.gap_before:.4f} -> {self.gap_after:.4f}")
        if self.validation is not None:
            lines.append(
                f"Gap (validation): {self.validation['gap_before']:.4f} -> "
                f"{self.validation['gap_after']:.4f}"
            )
        return "\n".join(lines)

    def print(self) -> None:
        """Print :meth:`summary`."""
        print(self.summary())


# --------------------------------------------------------------------------------------------
# the simulation gap (jitted; one compilation per catalogue and window shape)
# --------------------------------------------------------------------------------------------


def _full_features(effects: tuple):
    """Pointwise features ``(x, z) -> (q,)``: the paper's 16 then every effect's terms."""
    offsets = []
    off = 4
    for e in effects:
        offsets.append((off, off + e.n_aux))
        off += e.n_aux

    def fn(x, z):
        beta = z[:4]
        parts = [paper_theta(x, beta)]
        for e, (a, b) in zip(effects, offsets, strict=True):
            parts.append(e.terms(x, beta, z[a:b]))
        return jnp.concatenate(parts)

    return fn


@functools.lru_cache(maxsize=16)
def _window_simulator(effects: tuple, horizon: int, substeps: int):
    fn = _full_features(effects)

    def sim_one(xi, x0, zs, hs):
        def rhs(x, z):
            return fn(x, z) @ xi

        def step(x, inp):
            z, h_total = inp
            h = h_total / substeps

            def sub(_, x):
                k1 = rhs(x, z)
                k2 = rhs(x + h / 2 * k1, z)
                k3 = rhs(x + h / 2 * k2, z)
                k4 = rhs(x + h * k3, z)
                return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

            x_next = jax.lax.fori_loop(0, substeps, sub, x)
            return x_next, x_next

        _, xs = jax.lax.scan(step, x0, (zs, hs))
        return jnp.concatenate([x0[None], xs], axis=0)

    @jax.jit
    def run(xis, x, z, t, starts):
        idx = starts[:, None] + jnp.arange(horizon)[None, :]
        x0s = x[starts]
        zs = z[idx[:, :-1]]
        hs = t[idx[:, 1:]] - t[idx[:, :-1]]
        sims = jax.vmap(lambda xi: jax.vmap(lambda a, b, c: sim_one(xi, a, b, c))(x0s, zs, hs))(xis)
        return sims, x[idx]

    return run


def simulation_gap(
    xis: Sequence[np.ndarray],
    effects: tuple,
    x: np.ndarray,
    z: np.ndarray,
    t: np.ndarray,
    horizon: float = 0.25,
    substeps: int = 2,
    first: int = 0,
):
    """Short-horizon simulation error of several coefficient sets on one flight.

    Args:
        xis: coefficient matrices ``(q, 12)`` on the full catalogue features (paper's 16, then
            the terms of ``effects``).
        effects: the effects whose terms follow the paper's columns.
        x: logged states ``(m, 12)``; z: held inputs ``(m, p)`` (beta, then aux); t: ``(m,)``.
        horizon: window length in s; substeps: RK4 steps per sample interval; first: index
            of the first window's start.

    Returns:
        ``(gaps (k,), per_state (k, 12), sims (k, w, H, 12), logged (w, H, 12), starts)``: the
        gap of each coefficient set (see the module docstring), the per-state normalised RMS
        errors, the simulated windows and the logged ones.
    """
    dt = float(np.median(np.diff(t)))
    h = max(2, int(round(horizon / dt)) + 1)
    m = x.shape[0]
    starts = np.arange(first, m - h + 1, h - 1)
    run = _window_simulator(tuple(effects), h, substeps)
    sims, logged = run(
        jnp.asarray(np.stack(xis)), jnp.asarray(x), jnp.asarray(z), jnp.asarray(t), starts
    )
    sims, logged = np.asarray(sims), np.asarray(logged)
    scale = np.std(x, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    err = (sims - logged[None]) / scale
    err = np.where(np.isfinite(err), err, 1e6)
    per_state = np.sqrt(np.mean(err[:, :, 1:, :] ** 2, axis=(1, 2)))
    gaps = np.sqrt(np.mean(per_state[:, list(_DYNAMIC)] ** 2, axis=1))
    return gaps, per_state, sims, logged, starts


# --------------------------------------------------------------------------------------------
# the workflow
# --------------------------------------------------------------------------------------------


def _nominal_constants(xi) -> Nominal:
    xi = np.asarray(xi)
    return Nominal(
        mass=float(1.0 / xi[9, 8]) if xi[9, 8] != 0 else math.nan,
        inertia=tuple(
            float(1.0 / xi[i, j]) if xi[i, j] != 0 else math.nan
            for i, j in ((10, 9), (12, 10), (14, 11))
        ),
        gravity=float(xi[0, 8]),
    )


def _find(prob: _Problem, spec: dict, alpha_find: float):
    out = []
    resid = np.zeros_like(prob.b)
    for j in range(12):
        a, _ = prob.design(j, spec)
        _, r, _ = lstsq_fit(a, prob.b[:, j])
        resid[:, j] = r
        scale = np.sqrt(np.mean(prob.b[:, j] ** 2))
        w = whiteness_test(r)
        # Residuals at round-off level (noise-free kinematics) are not a discrepancy.
        exact = np.sqrt(np.mean(r**2)) <= 1e-9 * max(scale, 1e-300)
        w["flagged"] = bool((not exact) and w["p"] < alpha_find / 12.0)
        out.append(w)
    return out, resid


def _candidate(prob, eff, spec, find, alpha, min_explained):
    """Test adding ``eff`` to ``spec``: best setting, Wald, evidence, CV, explained share."""
    eqs = [e - 1 for e in eff.effect_equations]
    base = {j: prob.design(j, spec)[0] for j in eqs}
    rss_by_setting = []
    for s in eff.settings:
        trial = dict(spec, **{eff.name: s})
        per = []
        for j in eqs:
            a, _ = prob.design(j, trial)
            _, r, _ = lstsq_fit(a, prob.b[:, j])
            per.append(float(r @ r))
        rss_by_setting.append(per)
    rss_by_setting = np.asarray(rss_by_setting)
    best = int(np.argmin(rss_by_setting.sum(axis=1)))
    setting = eff.settings[best]
    if len(eff.settings) > 1:
        setting = _refine(prob, eff, spec, eqs, best)
    trial = dict(spec, **{eff.name: setting})
    w_total, k_total, cv0, cv1, rss0, rss1 = 0.0, 0, 0.0, 0.0, {}, {}
    for j in eqs:
        a1, labels = prob.design(j, trial)
        group = np.array([lab[0] == eff.name for lab in labels])
        w, k, _, _, r1 = wald_test(a1, prob.b[:, j], group)
        w_total += w
        k_total += k
        _, r0, _ = lstsq_fit(base[j], prob.b[:, j])
        rss0[j], rss1[j] = float(r0 @ r0), float(r1 @ r1)
        cv0 += blocked_cv_rss(base[j], prob.b[:, j], prob.folds)
        cv1 += blocked_cv_rss(a1, prob.b[:, j], prob.folds)
    n_set = 1 if len(eff.settings) > 1 else 0
    dof = k_total + n_set
    ev = EffectEvidence(name=eff.name, equations=list(eff.effect_equations))
    ev.wald = w_total
    ev.dof = dof
    ev.p_value = float(stats.chi2.sf(w_total, max(dof, 1))) if k_total else 1.0
    ev.evidence = w_total - dof * math.log(prob.rows) if k_total else -math.inf
    ev.cv_gain = 1.0 - cv1 / cv0 if cv0 > 0 else 0.0
    flagged = [j for j in eqs if find[j]["flagged"]]
    excess = sum(max(rss0[j] - prob.rows * find[j]["noise_var"], 0.0) for j in flagged)
    if flagged and excess > 0:
        ev.explained = sum(rss0[j] - rss1[j] for j in flagged) / excess
    if n_set:
        ev.setting = float(setting)
        ev.setting_interval = _profile_interval(prob, eff, spec, eqs, float(setting))
    reasons = []
    if not ev.p_value < alpha:
        reasons.append(f"not significant (p = {ev.p_value:.2g} >= {alpha:g})")
    if not ev.evidence > 0:
        reasons.append(f"does not pay for itself (evidence {ev.evidence:.1f} <= 0)")
    if not ev.cv_gain > 0:
        reasons.append(f"no held-out improvement (CV gain {100 * ev.cv_gain:.2f}%)")
    if np.isfinite(ev.explained) and ev.explained < min_explained:
        reasons.append(
            f"explains only {100 * ev.explained:.0f}% of the excess residual in the "
            "disagreeing equations"
        )
    ev.reason = "; ".join(reasons)
    return ev, setting


def _rss(prob, eff, spec, eqs, setting):
    trial = dict(spec, **{eff.name: setting})
    total = 0.0
    for j in eqs:
        _, r, _ = lstsq_fit(prob.design(j, trial)[0], prob.b[:, j])
        total += float(r @ r)
    return total


def _profile_interval(prob, eff, spec, eqs, setting):
    """95% profile-likelihood interval of a positive setting.

    The profile is ``sum_j (RSS_j(s) - RSS_j(s*)) / sigma_j^2`` with ``sigma_j^2`` the residual
    variance of equation ``j`` at the optimum ``s*``; the interval is where it stays below the
    chi-square(1) 95% quantile, searched within the catalogue's grid.
    """
    from scipy.optimize import brentq

    grid = np.asarray(eff.settings, float)
    trial = dict(spec, **{eff.name: setting})
    rss_star, sig2 = {}, {}
    for j in eqs:
        _, r, _ = lstsq_fit(prob.design(j, trial)[0], prob.b[:, j])
        rss_star[j] = float(r @ r)
        sig2[j] = max(rss_star[j] / max(prob.rows - 1, 1), 1e-300)

    def prof(v):
        tr = dict(spec, **{eff.name: float(np.exp(v))})
        tot = 0.0
        for j in eqs:
            _, r, _ = lstsq_fit(prob.design(j, tr)[0], prob.b[:, j])
            tot += (float(r @ r) - rss_star[j]) / sig2[j]
        return tot - stats.chi2.ppf(0.95, 1)

    v0 = np.log(setting)
    ends = []
    for edge in (np.log(grid.min()), np.log(grid.max())):
        if prof(edge) <= 0:
            ends.append(float(np.exp(edge)))
        else:
            ends.append(float(np.exp(brentq(prof, min(v0, edge), max(v0, edge), xtol=1e-4))))
    return ends[0], ends[1]


def _refine(prob, eff, spec, eqs, best):
    """Continuous minimum of the residual over the setting, between the grid neighbours."""
    from scipy.optimize import minimize_scalar

    grid = np.asarray(eff.settings, float)
    if not np.all(grid > 0):
        return eff.settings[best]
    lo = np.log(grid[max(best - 1, 0)])
    hi = np.log(grid[min(best + 1, grid.size - 1)])
    res = minimize_scalar(
        lambda v: _rss(prob, eff, spec, eqs, float(np.exp(v))),
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 0.005},
    )
    v = float(np.exp(res.x))
    return v if res.fun <= _rss(prob, eff, spec, eqs, eff.settings[best]) else eff.settings[best]


def _regimes(flight: Flight, rows: np.ndarray):
    x = np.asarray(flight.x)[rows]
    beta = np.asarray(flight.beta)
    h = -x[:, 2]
    speed = np.linalg.norm(x[:, 6:9], axis=1)
    yaw = np.abs(x[:, 11])
    body = np.hypot(x[:, 9], x[:, 10])
    db = np.abs(np.diff(beta, axis=0, prepend=beta[:1])) / (np.std(beta, axis=0) + 1e-300)
    db = db.sum(axis=1)[rows]

    def high(v):
        return v > np.quantile(v, 0.75)

    return {
        "near the ground (h < 0.15 m)": h < 0.15,
        "at speed (top quarter of |v|)": high(speed),
        "at high yaw rate (top quarter of |r|)": high(yaw),
        "at high roll/pitch rate (top quarter)": high(body),
        "at fast input changes (top quarter of |d beta|)": high(db),
    }


def _locate(t, r, noise_var, regimes, window):
    """Located segments and regime enrichment of one equation's residual."""
    w = max(3, int(window))
    kernel = np.ones(w) / w
    smooth = np.convolve(r - r.mean(), kernel, mode="same")
    level = 3.0 * np.sqrt(noise_var / w)
    on = np.abs(smooth) > level
    segs = []
    k = 0
    while k < on.size:
        if on[k]:
            j = k
            while j < on.size and on[j]:
                j += 1
            if j - k >= w:
                segs.append((float(t[k]), float(t[min(j, t.size - 1)])))
            k = j
        else:
            k += 1
    energy = np.clip(smooth**2 - noise_var / w, 0.0, None)
    total = energy.sum()
    enrich = {}
    for name, sel in regimes.items():
        sel = sel[: r.size]
        share_t = sel.mean()
        if total > 0 and 0 < share_t < 1:
            enrich[name] = float((energy[sel].sum() / total) / share_t)
    dominant = None
    if enrich:
        name, val = max(enrich.items(), key=lambda kv: kv[1])
        if val >= 1.5:
            dominant = f"{name}: {val:.1f}x its share of time"
    segs.sort(key=lambda ab: -(ab[1] - ab[0]))
    return (
        {
            "segments": segs[:8],
            "time_share": float(on.mean()),
            "enrichment": enrich,
            "dominant_regime": dominant,
        },
        smooth,
        level,
    )


def _final_fit(prob: _Problem, spec: dict, effects: tuple):
    """Masked STLSQ on the full catalogue features; HAC standard errors per coefficient."""
    blocks = [prob.paper]
    mask_parts = [paper_mask()]
    for e in effects:
        k = len(e.term_names)
        if e.name in spec:
            blocks.append(prob.block(e, spec[e.name]))
            mk = np.zeros((k, 12), bool)
            for i, q in enumerate(e.equations):
                mk[i, [v - 1 for v in q]] = True
        else:
            blocks.append(np.zeros((prob.rows, k)))
            mk = np.zeros((k, 12), bool)
        mask_parts.append(mk)
    theta = np.concatenate(blocks, axis=1)
    mask = np.concatenate(mask_parts, axis=0)
    # Masked STLSQ at threshold 0 (Listing A3 with the template as the structure) is the
    # least-squares refit of every equation on its template; solved here equation by equation
    # (scaled columns), which avoids a recompilation of the jitted STLSQ for every new support.
    xi = np.zeros((theta.shape[1], 12))
    for j in range(12):
        rows = np.flatnonzero(mask[:, j])
        xi[rows, j] = lstsq_fit(theta[:, rows], prob.b[:, j])[0]
    se = np.full_like(xi, np.nan)
    for j in range(12):
        rows = np.flatnonzero(mask[:, j])
        a = theta[:, rows]
        r = prob.b[:, j] - a @ xi[rows, j]
        cov = hac_covariance(a, r)
        se[rows, j] = np.sqrt(np.clip(np.diag(cov), 0, None))
    return xi, se, mask


def _model(xi_full, effects, spec):
    """A :class:`SINDyModel` on the paper's library plus the named effects' terms."""
    keep = list(range(16))
    names = list(PAPER_NAMES)
    chosen = []
    off = 16
    for e in effects:
        k = len(e.term_names)
        if e.name in spec:
            keep += list(range(off, off + k))
            names += [f"{t} [{e.name}]" for t in e.term_names]
            chosen.append(e)
        off += k
    fn = _full_features(tuple(chosen))
    lib = Library(lambda x, z: fn(x, z), tuple(names))
    return SINDyModel(jnp.asarray(xi_full[keep]), lib, STATE_NAMES)


def _sim_inputs(prob: _Problem, effects, spec):
    parts = [np.asarray(prob.flight.beta)]
    for e in effects:
        if e.n_aux:
            s = spec.get(e.name, e.settings[0])
            parts.append(prob.aux(e, s, for_simulation=True))
    return np.concatenate(parts, axis=1)


def discover(
    flight: Flight | str | os.PathLike,
    validate: Flight | str | os.PathLike | None = None,
    *,
    effects: Sequence[str | Effect] | None = None,
    use_derivatives: bool = True,
    alpha: float = 1e-4,
    alpha_find: float = 1e-3,
    min_explained: float = 0.25,
    horizon: float = 0.25,
    rotor_radius: float = 0.033,
    max_effects: int = 4,
    burn_in: float = 0.1,
) -> DiscoveryReport:
    """Find where the paper's model and a flight disagree, name the missing effect, add it.

    See the module docstring for the tests and the gap metric.

    Args:
        flight: the training flight (a :class:`~sindyjax.Flight` or a log path). Derivatives
            ``dx`` are used when present (and ``use_derivatives``); otherwise the held-input
            integral form. Rotor speeds ``u`` are optional; effects that need them are then
            reported as not testable.
        validate: an optional held-out flight of the same vehicle: the gap before/after is
            also measured there, with the models fitted on ``flight``.
        effects: the catalogue to select from (names or :class:`Effect`), default every
            registered effect (:func:`catalogue`).
        use_derivatives: set ``False`` to ignore logged derivatives (integral rows).
        alpha: significance level of each effect's HAC Wald test.
        alpha_find: family-wise level of the per-equation whiteness test (Bonferroni over 12).
        min_explained: share of the excess residual energy an effect must explain in the
            disagreeing equations it enters.
        horizon: simulation window of the gap in s.
        rotor_radius: rotor radius in m for the ground effect (ground plane at ``z = 0``).
        max_effects: at most this many effects are named.
        burn_in: seconds at the start of each flight left out of every regression and of the
            gap (the rotors' state at switch-on is unknown; a lag's start-up transient would
            otherwise read as a discrepancy).

    Returns:
        A :class:`DiscoveryReport`.

    Raises:
        ValueError: for a flight that is not one quadcopter flight (x (m, 12), beta (m, 4)),
            has fewer than 200 samples, NaN/inf values or non-increasing times; an unknown
            effect name; a validation flight missing signals the training flight has; bad
            options.
    """
    flight = _as_flight(flight, "flight")
    if validate is not None:
        validate = _as_flight(validate, "validate")
    for name, v in (("alpha", alpha), ("alpha_find", alpha_find)):
        if not 0 < v < 1:
            raise ValueError(f"{name} must lie in (0, 1); got {v}.")
    if not 0 <= min_explained <= 1:
        raise ValueError(f"min_explained must lie in [0, 1]; got {min_explained}.")
    if not burn_in >= 0:
        raise ValueError(f"burn_in must be non-negative; got {burn_in}.")
    if not horizon > 0 or not rotor_radius > 0:
        raise ValueError("horizon and rotor_radius must be positive.")
    pool = catalogue() if effects is None else tuple(get_effect(e) for e in effects)
    names = [e.name for e in pool]
    if len(set(names)) != len(names):
        raise ValueError(f"effects contains a name twice: {names}.")

    not_testable = []
    testable = []
    for e in pool:
        if e.needs_rotor_speeds and flight.u is None:
            not_testable.append({"name": e.name, "reason": "needs rotor speeds u1..u4, not logged"})
        elif e.needs_rotor_speeds and validate is not None and validate.u is None:
            not_testable.append(
                {"name": e.name, "reason": "the validation flight has no rotor speeds u1..u4"}
            )
        else:
            testable.append(e)
    testable = tuple(testable)

    prob = _Problem(flight, testable, rotor_radius, use_derivatives, burn_in)

    # 1-2. Nominal model and its residuals.
    find0, resid0 = _find(prob, {}, alpha_find)
    flagged0 = [j + 1 for j in range(12) if find0[j]["flagged"]]

    # 3. Forward group selection.
    spec: dict = {}
    named: list[EffectEvidence] = []
    last: dict[str, EffectEvidence] = {}
    find_cur = find0
    while len(named) < max_effects:
        results = []
        for e in testable:
            if e.name in spec:
                continue
            ev, setting = _candidate(prob, e, spec, find_cur, alpha, min_explained)
            last[e.name] = ev
            results.append((ev, setting))
        passing = [(ev, s) for ev, s in results if not ev.reason]
        if not passing:
            break
        ev, setting = max(passing, key=lambda es: es[0].evidence)
        ev.named = True
        spec[ev.name] = setting
        named.append(ev)
        find_cur, _ = _find(prob, spec, alpha_find)

    find1, resid1 = _find(prob, spec, alpha_find)
    unexplained = [j + 1 for j in range(12) if find1[j]["flagged"]]

    # 4. Add: final refit, uncertainties, physical readings.
    xi_nom, _, _ = _final_fit(prob, {}, testable)
    xi_fin, se_fin, _ = _final_fit(prob, spec, testable)
    nominal = _nominal_constants(xi_nom)
    off = 16
    offsets = {}
    for e in testable:
        offsets[e.name] = off
        off += len(e.term_names)
    for ev in named:
        e = next(x for x in testable if x.name == ev.name)
        o = offsets[e.name]
        coefs = {}
        for i, (tn, q) in enumerate(zip(e.term_names, e.equations, strict=True)):
            for eq in q:
                v, s = float(xi_fin[o + i, eq - 1]), float(se_fin[o + i, eq - 1])
                coefs[(tn, eq)] = (v, s)
                ev.coefficients[f"{tn} (eq {eq})"] = (v, s)
        if e.interpret is not None:
            ev.physical = dict(e.interpret(coefs, _nominal_constants(xi_fin), spec[e.name]))
        if ev.setting is not None and e.interpret is not None and "tau" in ev.physical:
            lo, hi = ev.setting_interval
            ev.physical["tau"] = (1e3 * ev.setting, 1e3 * (hi - lo) / 3.92, "ms")

    # Equations where the nominal model disagrees: failed whiteness, or entered by a named
    # effect (its targeted test is more powerful than the generic one).
    disagree = set(flagged0)
    for ev in named:
        disagree.update(ev.equations)
    equations = sorted(disagree)

    # 5. Gaps.
    def norm_resid(p, xi):
        full = [p.paper] + [
            p.block(e, spec.get(e.name, e.settings[0]))
            if e.name in spec
            else np.zeros((p.rows, len(e.term_names)))
            for e in testable
        ]
        theta = np.concatenate(full, axis=1)
        r = p.b - theta @ xi
        sd = np.std(p.b, axis=0)
        return np.sqrt(np.mean(r**2, axis=0)) / np.where(sd > 0, sd, 1.0)

    z_train = _sim_inputs(prob, testable, spec)
    gaps, per_state, sims, logged, starts = simulation_gap(
        [xi_nom, xi_fin],
        testable,
        prob.flight.x,
        z_train,
        prob.flight.t,
        horizon,
        first=int(prob.keep[0]),
    )
    validation = None
    val_resid = None
    val_traces = {}
    if validate is not None:
        vprob = _Problem(validate, testable, rotor_radius, use_derivatives, burn_in)
        z_val = _sim_inputs(vprob, testable, spec)
        vg, vps, vsims, vlogged, vstarts = simulation_gap(
            [xi_nom, xi_fin],
            testable,
            vprob.flight.x,
            z_val,
            vprob.flight.t,
            horizon,
            first=int(vprob.keep[0]),
        )
        validation = {"gap_before": float(vg[0]), "gap_after": float(vg[1])}
        val_resid = {"before": norm_resid(vprob, xi_nom), "after": norm_resid(vprob, xi_fin)}
        val_traces = {
            "val_sims": vsims,
            "val_logged": vlogged,
            "val_starts": vstarts,
            "val_t": np.asarray(validate.t),
            "val_per_state": vps,
        }

    # Where the nominal residual sits.
    t_rows = prob.t_rows
    dt = float(np.median(np.diff(flight.t)))
    window = max(3, int(round(0.05 / dt)))
    regimes = _regimes(flight, prob.keep)
    location = {}
    smooths = {}
    for eq in equations:
        j = eq - 1
        loc, smooth, level = _locate(t_rows, resid0[:, j], find0[j]["noise_var"], regimes, window)
        location[eq] = loc
        smooths[eq] = (smooth, level)

    traces = {
        "t": t_rows,
        "resid_before": resid0,
        "resid_after": resid1,
        "smooth": smooths,
        "sims": sims,
        "logged": logged,
        "starts": starts,
        "sim_t": np.asarray(flight.t),
        "per_state": per_state,
        "horizon": horizon,
        **val_traces,
    }
    tested = [last[e.name] for e in testable if e.name in last]
    return DiscoveryReport(
        discrepancy=bool(equations),
        equations=equations,
        effects=named,
        tested=tested,
        not_testable=not_testable,
        unexplained=unexplained,
        gap_before=float(gaps[0]),
        gap_after=float(gaps[1]),
        validation=validation,
        residual_before=norm_resid(prob, xi_nom),
        residual_after=norm_resid(prob, xi_fin),
        validation_residual=val_resid,
        find_before=find0,
        find_after=find1,
        location=location,
        nominal=nominal,
        nominal_model=_model(xi_nom, testable, {}),
        model=_model(xi_fin, testable, spec),
        mode=prob.mode,
        settings=dict(spec),
        traces=traces,
        _effects=testable,
        _rotor_radius=float(rotor_radius),
    )


# --------------------------------------------------------------------------------------------
# the same selection on any regression rows (e.g. a real log with only some equations)
# --------------------------------------------------------------------------------------------


class _RowsProblem:
    """Duck-typed :class:`_Problem` over given rows ``b ~= A Xi`` and candidate blocks."""

    def __init__(self, theta, target, mask, blocks, block_size):
        self.paper = np.asarray(theta, float)
        self.b = np.asarray(target, float)
        self.mask = np.asarray(mask, bool)
        self.blocks = blocks
        self.rows = self.b.shape[0]
        self.folds = cv_folds(self.rows, block=block_size)

    def design(self, eq, spec):
        cols = [self.paper[:, self.mask[:, eq]]]
        labels = [("paper", int(i)) for i in np.flatnonzero(self.mask[:, eq])]
        for name, (a, eqs) in self.blocks.items():
            if name in spec:
                idx = [i for i, q in enumerate(eqs) if eq + 1 in q]
                if idx:
                    cols.append(a[:, idx])
                    labels += [(name, i) for i in idx]
        return np.concatenate(cols, axis=1), labels


@dataclasses.dataclass
class RowsDiscovery:
    """Result of :func:`find_and_name`.

    Attributes:
        equations: 1-based equations whose nominal residual fails the whiteness test.
        named: the named candidate groups (:class:`EffectEvidence`, coefficients filled).
        tested: evidence of every candidate group at its last test.
        unexplained: equations still failing after adding the named groups.
        find_before, find_after: per-equation whiteness statistics.
        residual_before, residual_after: per-equation RMS residual / std of the target.
    """

    equations: list[int]
    named: list[EffectEvidence]
    tested: list[EffectEvidence]
    unexplained: list[int]
    find_before: list[dict]
    find_after: list[dict]
    residual_before: np.ndarray
    residual_after: np.ndarray


def find_and_name(
    theta: np.ndarray,
    target: np.ndarray,
    mask: np.ndarray,
    candidates: dict,
    *,
    alpha: float = 1e-4,
    alpha_find: float = 1e-3,
    min_explained: float = 0.25,
    cv_block: int = 20,
    max_effects: int = 4,
) -> RowsDiscovery:
    """The Find and Name steps of :func:`discover` on arbitrary regression rows.

    For data that are not a whole 12-state quadcopter flight (e.g. the Crazyflie log's three
    angular-rate equations): the nominal model is least squares of ``target`` on ``theta``
    within ``mask``; each candidate group is tested exactly as in :func:`discover` (HAC Wald,
    Schwarz evidence, blocked CV, share of the excess explained) and forward-selected.
    Rows should be in time order (the whiteness test and the CV blocks rely on it).

    Args:
        theta: nominal candidate columns ``(r, q)``.
        target: regression targets ``(r, n)``.
        mask: ``(q, n)`` nominal structure.
        candidates: ``{name: (columns (r, k), [1-based equations of each column])}``.
        alpha, alpha_find, min_explained, max_effects: as in :func:`discover`.
        cv_block: rows per cross-validation block.

    Returns:
        A :class:`RowsDiscovery`.

    Raises:
        ValueError: for inconsistent shapes or non-finite values.
    """
    theta = np.asarray(theta, float)
    target = np.asarray(target, float)
    mask = np.asarray(mask, bool)
    if theta.ndim != 2 or target.ndim != 2 or theta.shape[0] != target.shape[0]:
        raise ValueError(
            f"theta (r, q) and target (r, n) must share their rows; got {theta.shape} and "
            f"{target.shape}."
        )
    n = target.shape[1]
    if mask.shape != (theta.shape[1], n):
        raise ValueError(f"mask must be (q, n) = {(theta.shape[1], n)}; got {mask.shape}.")
    if theta.shape[0] < 100:
        raise ValueError(f"at least 100 rows are needed; got {theta.shape[0]}.")
    blocks = {}
    pseudo = []
    for name, (cols, eqs) in candidates.items():
        cols = np.asarray(cols, float)
        if cols.ndim == 1:
            cols = cols[:, None]
        eqs = [tuple([q]) if np.isscalar(q) else tuple(q) for q in eqs]
        if cols.shape[0] != theta.shape[0] or cols.shape[1] != len(eqs):
            raise ValueError(
                f"candidate {name!r}: columns must be (r, k) with one equation list per column; "
                f"got {cols.shape} and {len(eqs)} lists."
            )
        if any(e < 1 or e > n for q in eqs for e in q):
            raise ValueError(f"candidate {name!r}: equations must lie in 1..{n}.")
        blocks[name] = (cols, eqs)
        pseudo.append(
            dataclasses.make_dataclass(
                "_Group", ["name", "effect_equations", "settings"], frozen=True
            )(name, tuple(sorted({e for q in eqs for e in q})), (None,))
        )
    for a, what in ((theta, "theta"), (target, "target")):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{what} contains NaN or inf.")
    prob = _RowsProblem(theta, target, mask, blocks, cv_block)

    def find(spec):
        out, resid = [], np.zeros_like(target)
        for j in range(n):
            a, _ = prob.design(j, spec)
            _, r, _ = lstsq_fit(a, target[:, j])
            resid[:, j] = r
            w = whiteness_test(r)
            w["flagged"] = bool(w["p"] < alpha_find / n)
            out.append(w)
        return out, resid

    find0, r0 = find({})
    spec, named, last = {}, [], {}
    cur = find0
    while len(named) < max_effects:
        results = []
        for g in pseudo:
            if g.name in spec:
                continue
            ev, _ = _candidate(prob, g, spec, cur, alpha, min_explained)
            last[g.name] = ev
            results.append(ev)
        passing = [ev for ev in results if not ev.reason]
        if not passing:
            break
        ev = max(passing, key=lambda e: e.evidence)
        ev.named = True
        spec[ev.name] = None
        named.append(ev)
        cur, _ = find(spec)
    find1, r1 = find(spec)
    for ev in named:
        cols, eqs = blocks[ev.name]
        for j in ev.equations:
            a, labels = prob.design(j - 1, spec)
            c, r, _ = lstsq_fit(a, target[:, j - 1])
            se = np.sqrt(np.clip(np.diag(hac_covariance(a, r)), 0, None))
            for k, lab in enumerate(labels):
                if lab[0] == ev.name:
                    ev.coefficients[f"{ev.name}[{lab[1]}] (eq {j})"] = (float(c[k]), float(se[k]))
    sd = np.std(target, axis=0)
    sd = np.where(sd > 0, sd, 1.0)
    return RowsDiscovery(
        equations=[j + 1 for j in range(n) if find0[j]["flagged"]],
        named=named,
        tested=[last[g.name] for g in pseudo if g.name in last],
        unexplained=[j + 1 for j in range(n) if find1[j]["flagged"]],
        find_before=find0,
        find_after=find1,
        residual_before=np.sqrt(np.mean(r0**2, axis=0)) / sd,
        residual_after=np.sqrt(np.mean(r1**2, axis=0)) / sd,
    )
