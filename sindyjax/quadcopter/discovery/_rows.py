"""Regression rows of the discrepancy workflow: the paper's columns, effect columns, targets.

:class:`FlightRows`: a whole 12-state quadcopter flight, with logged derivatives or the
held-input integral rows ``x[k+1] - x[k]`` (:func:`sindyjax.data.integral_regression`), the
paper's 16 columns and the terms of every catalogued effect at a setting, behind the row
interface of the generic engine (:class:`sindyjax.discrepancy.GivenRows`).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import os

import jax
import numpy as np

from ... import _jit
from ..._host import to_device
from ...data import Flight, FlightSet, integral_regression, load_flight
from ...data._integral import CHUNK_SAMPLES
from ...data._multi import flight_segments
from ...discrepancy import (
    Effect,
    call_terms,
    centred_mean,
    cosine_basis,
    cv_folds,
    interpolation_knots,
    interval_means,
    orthonormal,
    settled_smoothing,
)
from .._library import paper_mask
from ._gap import features_key, full_features
from ._signals import Signals

__all__ = [
    "MIN_DURATION",
    "FlightRows",
    "FlightSetRows",
    "as_flight",
    "as_flights",
    "check_duration",
    "flight_duration",
    "flight_rows",
    "joined_flight",
    "original_clock",
    "reversed_signals",
]

#: Least total flight time (s) the workflow accepts, over one flight or several. The slowly
#: varying force check classifies the residual energy below 2 Hz (gusts against noise); at a
#: spectral resolution of 1/T it needs at least 8 frequencies there, T >= 4 s. The nuisance
#: it then partials out (below 1 Hz) has 2 T cosines: at T = 4 s, eight.
MIN_DURATION = 4.0


def _check_arrays(what, m, u, dx, arrays):
    if u is not None and u.shape != (m, 4):
        raise ValueError(f"{what}: rotor speeds u must be (m, 4) = ({m}, 4); got {u.shape}.")
    if dx is not None and dx.shape != (m, 12):
        raise ValueError(f"{what}: derivatives dx must be (m, 12) = ({m}, 12); got {dx.shape}.")
    for name, a in arrays:
        if a is not None and not np.all(np.isfinite(a)):
            raise ValueError(
                f"{what}: {name} contains NaN or inf; remove or repair those samples first."
            )


def as_flight(flight, what: str, min_samples: int = 3) -> Flight:
    """One quadcopter flight as NumPy arrays, checked (one-line ``ValueError`` otherwise)."""
    if isinstance(flight, (str, os.PathLike)):
        flight = load_flight(flight)
    if not isinstance(flight, Flight):
        raise ValueError(
            f"{what} must be a sindyjax.Flight or the path of a flight log (CSV/NPZ); got "
            f"{type(flight).__name__}."
        )
    t, x, beta = (np.asarray(a, float) for a in (flight.t, flight.x, flight.beta))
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
    if m < min_samples:
        raise ValueError(f"{what} has {m} samples; a flight needs at least {min_samples}.")
    if not np.all(np.diff(t) > 0):
        raise ValueError(f"{what}: sample times t must be strictly increasing.")
    u = None if flight.u is None else np.asarray(flight.u, float)
    dx = None if flight.dx is None else np.asarray(flight.dx, float)
    _check_arrays(what, m, u, dx, (("t", t), ("x", x), ("beta", beta), ("u", u), ("dx", dx)))
    return Flight(t, x, beta, u, dx)


def original_clock(flight: Flight) -> tuple[Flight, dict | None]:
    """The flight on its states' original clock when they were linearly interpolated onto a
    faster one (:func:`sindyjax.discrepancy.interpolation_knots`), with the inputs averaged
    over each original interval, and the processing entry; else the flight and ``None``."""
    x = np.asarray(flight.x)
    knots = interpolation_knots(x)
    if knots is None:
        return flight, None
    t = np.asarray(flight.t)
    u = None if flight.u is None else interval_means(flight.u, knots)
    dx = None if flight.dx is None else np.asarray(flight.dx)[knots]
    out = Flight(t[knots], x[knots], interval_means(flight.beta, knots), u, dx)
    fast = 1.0 / float(np.median(np.diff(t)))
    slow = 1.0 / float(np.median(np.diff(t[knots])))
    entry = {
        "kind": "interpolated states",
        "evidence": f"the states of {100 * (1 - knots.size / t.size):.0f}% of the samples lie "
        f"exactly on the line through their neighbours: sampled at {slow:.3g} Hz and "
        f"interpolated onto {fast:.3g} Hz",
        "action": f"rows on the {slow:.3g} Hz samples, inputs averaged over each interval",
    }
    return out, entry


def reversed_signals(sig: Signals) -> Signals:
    """The signals run backwards in time (for the causality check of filtered settings)."""
    t = sig.t[-1] + sig.t[0] - sig.t[::-1]
    u = None if sig.u is None else sig.u[::-1]
    return dataclasses.replace(sig, t=t, x=sig.x[::-1], beta=sig.beta[::-1], u=u)


# The features below are jitted: the integral rows call them once per quadrature node and
# a nested jit is traced once (and inlined into the one program); at top level (the
# logged-derivative rows) each is its own program. One object per effect tuple or terms
# function (lru_cache), so each is traced and lowered once per flight shape, and two effects
# sharing a terms function share its programs.


@functools.lru_cache(maxsize=16)
def _joint_features(effects: tuple):
    """``features(x (m, 12), z (m, p)) -> (m, q)``: the paper's 16 columns, then the terms of
    ``effects`` (``z``: beta, then each effect's aux)."""
    return _jit.jit(jax.vmap(full_features(effects)), key=("joint", features_key(effects)))


@functools.lru_cache(maxsize=64)
def _term_features(terms):
    """``features(x, z)`` of one effect's terms, ``z = [beta, aux]``."""

    def effect_terms(x, z):
        return jax.vmap(lambda xk, bk, ak: call_terms(terms, xk, bk, ak))(x, z[:, :4], z[:, 4:])

    return _jit.jit(effect_terms, key=terms)


def _pointwise(features, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``features(x, z)`` of a long log in pieces of ``CHUNK_SAMPLES`` samples (the last one
    padded): one compiled program for every long log, and a bounded device memory a call."""
    m, n = x.shape[0], CHUNK_SAMPLES
    out = None
    for lo in range(0, m, n):
        xs, zs = x[lo : lo + n], z[lo : lo + n]
        rows = xs.shape[0]
        if rows < n:
            xs = np.concatenate([xs, np.repeat(xs[-1:], n - rows, 0)])
            zs = np.concatenate([zs, np.repeat(zs[-1:], n - rows, 0)])
        part = np.asarray(features(to_device(xs), to_device(zs)))[:rows]
        if out is None:
            out = np.empty((m,) + part.shape[1:])
        out[lo : lo + rows] = part
    return out


class FlightRows:
    """Regression rows of one flight for the paper's library and every effect's terms.

    The paper's columns and the terms of every effect with a single setting come from one
    program at construction; an effect with a setting grid (a filter's time constant) has its
    own program, run for each setting asked for. An effect's columns are checked when its
    block is first asked for.

    Attributes:
        mode: ``"derivatives"`` or ``"integral"``.
        smoothing: width (samples) of the centred moving mean the logged states are found to
            have been smoothed with (1: none), applied to the inputs; ``smoothing_gain``
            its log-likelihood gain (:func:`sindyjax.discrepancy.settled_smoothing`).
        paper: the paper's 16 columns ``(r, 16)``; b: targets ``(r, 12)``.
        keep: flight sample index of each row (after the burn-in).
        rows, n_eq, folds, scale: row count, 12, CV fold of each row, RMS of each target.
    """

    def __init__(
        self,
        flight: Flight,
        effects,
        rotor_radius,
        use_derivatives,
        burn_in=0.0,
        smoothing="auto",
        min_rows: int = 100,
    ):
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
        # On the device once: no transfer, and no "stage" program, per regression.
        self._t, self._x = to_device(self.signals.t), to_device(self.signals.x)
        self._blocks = {}
        self._bases, self._linear_checked = {}, {}  # per-signal columns of a setting search
        fixed = tuple(e for e in self.effects if len(e.settings) == 1)
        self.smoothing, self.smoothing_gain = 1, 0.0
        a, b = self._regress(_joint_features(fixed), [self.aux(e, e.settings[0]) for e in fixed])
        if smoothing == "defer":
            # A flight of a set: the set estimates one smoother on all its flights' rows.
            self.raw = (a, b)
        elif smoothing == "auto" and self.mode == "integral":
            # Non-causal smoothing of the states (see sindyjax.discrepancy._processing): the
            # saturated columns at hand (the paper's and every single-setting effect's),
            # settled against the setting effects' columns (a lag is not a smoothing).
            finite = np.all(np.isfinite(a), axis=0)
            self.smoothing, self.smoothing_gain = settled_smoothing(
                a[:, finite], b, self.setting_families()
            )
        elif smoothing not in ("auto", "defer"):
            self.smoothing = int(smoothing)
        if self.smoothing > 1:
            # Model the smoothing where it acts: the held inputs (and the effects' input-derived
            # signals) step, the states do not; features of the smoothed states are already
            # the smoothed features to second order, features of the inputs are not.
            a, b = self._regress(
                _joint_features(fixed), [self.aux(e, e.settings[0]) for e in fixed]
            )
        t = self.signals.t[: b.shape[0]]
        h = self.smoothing // 2
        idx = np.arange(t.shape[0])
        self.keep = np.flatnonzero((t >= t[0] + burn_in) & (idx >= h) & (idx < t.shape[0] - h))
        if self.keep.size < min_rows:
            raise ValueError(
                f"burn_in = {burn_in} s leaves {self.keep.size} regression rows of a "
                f"{t[-1] - t[0]:.3g} s flight; at least {min_rows} are needed."
            )
        self.paper, self.b = a[self.keep, :16], b[self.keep]
        self.t_rows = t[self.keep]
        self.rows, self.n_eq = self.b.shape
        self.folds = cv_folds(self.rows)
        self.scale = np.sqrt(np.mean(self.b**2, axis=0))
        self.mask = paper_mask()
        self.slow = None  # orthonormal slowly varying functions partialled out (remove_slow)
        # The single-setting effects' columns on every sample, unchecked, by block key.
        ends = np.cumsum([16] + [len(e.term_names) for e in fixed])
        self._joint = {
            (e.name, e.settings[0]): a[:, i:j]
            for e, i, j in zip(fixed, ends[:-1], ends[1:], strict=True)
        }

    def remove_slow(self, cutoff_hz: float, through: Effect | None = None) -> int:
        """Partial a slowly varying disturbance out of every row; returns its dimension.

        The zero-mean cosines of the row times up to ``cutoff_hz`` (a smooth force of unknown
        shape: gusts on a drag, a drifting offset) are projected out of the targets and of
        every column. By Frisch-Waugh-Lovell the coefficients, residuals and covariances are
        those of the model with the disturbance as a nuisance term in every equation. Constant
        columns stay, so a steady force is still read; what an effect's columns share with
        the disturbance's band is given up (a drag is then read from the velocity's faster
        part).

        ``through``: an effect whose columns the disturbance also enters through (the wind's
        columns: a wind that varies in time acts through the rotor drag's geometry, so a
        gust also leaves the tilt times a slow function in the vertical force). Each of its
        columns times each cosine is partialled out as well, which leaves a drag only the
        velocity above ``cutoff_hz`` to be read from. Rows already rid of the cosines alone
        may be given: the wider span contains theirs.
        """
        basis = cosine_basis(self.t_rows, cutoff_hz, self.rows)
        if basis.shape[1] == 0:
            return 0
        if through is not None:
            # The wind's columns repeat one product (-n_x n_y in eqs 7 and 8): the stacked
            # functions are rank-deficient, and orthonormal() keeps their span only.
            aux = self.aux(through, through.settings[0])
            raw = self._regress(_term_features(through.terms), [aux])[0][self.keep]
            mods = raw / np.sqrt(np.mean(raw**2, axis=0) + 1e-300)
            basis = np.concatenate([basis, *(m[:, None] * basis for m in mods.T)], axis=1)
        self.slow = orthonormal(basis)
        self.paper, self.b = self._project(self.paper), self._project(self.b)
        self._blocks = {key: self._project(v) for key, v in self._blocks.items()}
        return int(self.slow.shape[1])

    def widened(self, cutoff_hz: float, through: Effect) -> FlightRows:
        """A copy of these rows with the disturbance also partialled out ``through`` an
        effect's columns (:meth:`remove_slow`); these rows are left as they are."""
        new = copy.copy(self)
        new._blocks, new._joint = dict(self._blocks), dict(self._joint)
        new.remove_slow(cutoff_hz, through)
        return new

    def _project(self, a: np.ndarray) -> np.ndarray:
        if self.slow is None:
            return a
        return a - self.slow @ (self.slow.T @ a)

    def setting_families(self) -> list:
        """``(grid, columns(setting))`` of each effect with a setting search: its columns on
        every sample, unsmoothed, for :func:`sindyjax.discrepancy.settled_smoothing`."""
        return [
            (e.settings, functools.partial(self._unsmoothed_columns, e))
            for e in self.effects
            if len(e.settings) > 1
        ]

    def _unsmoothed_columns(self, effect: Effect, setting) -> np.ndarray:
        return self._regress(_term_features(effect.terms), [self.aux(effect, setting)])[0]

    def _regress(self, features, aux):
        """Columns ``features(x, z)`` and targets on every sample, ``z = [beta, *aux]``."""
        z = np.concatenate([self.signals.beta, *aux], axis=1)
        z = centred_mean(z, getattr(self, "smoothing", 1))
        if self.mode == "derivatives":
            if z.shape[0] > CHUNK_SAMPLES:
                return _pointwise(features, self.signals.x, z), np.asarray(self.flight.dx)
            return np.asarray(features(self._x, to_device(z))), np.asarray(self.flight.dx)
        a, b = integral_regression(
            Flight(self._t, self._x, to_device(z)), features, form="difference"
        )
        return np.asarray(a), np.asarray(b)

    def aux(self, effect: Effect, setting, for_simulation=False, signals=None):
        """The effect's held auxiliary signals ``(m, n_aux)`` at ``setting``."""
        sig = signals or (self.sim_signals if for_simulation else self.signals)
        if effect.aux is None:
            return np.zeros((self.signals.t.shape[0], 0))
        a = np.asarray(effect.aux(sig, setting), float)
        if a.shape != (sig.t.shape[0], effect.n_aux):
            raise ValueError(
                f"effect {effect.name!r}: aux must return (m, n_aux) = ({sig.t.shape[0]}, "
                f"{effect.n_aux}); got {a.shape}."
            )
        return a

    def columns(self, effect: Effect, aux: np.ndarray) -> np.ndarray:
        """The effect's regression columns ``(r, k)`` for given auxiliary signals (through
        the rows' estimated smoother, as every column)."""
        a, _ = self._regress(_term_features(effect.terms), [aux])
        return self._checked(effect, a)

    def _checked(self, effect: Effect, a: np.ndarray, kept: bool = False) -> np.ndarray:
        """The kept rows of an effect's columns on every sample (``kept``: given on the kept
        rows already), checked."""
        a = a if kept else a[self.keep]
        k = len(effect.term_names)
        if a.shape != (self.rows, k):
            raise ValueError(
                f"effect {effect.name!r}: terms must return {k} values per sample (one per "
                f"term name); got {a.shape[1:]}."
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"effect {effect.name!r}: its terms are NaN or inf on this log.")
        return self._project(a)

    def block(self, effect: Effect, setting) -> np.ndarray:
        """The effect's columns at ``setting`` (cached)."""
        key = (effect.name, setting)
        if key not in self._blocks:
            joint = self._joint.pop(key, None)
            if joint is None:
                self._blocks[key] = self.columns(effect, self.aux(effect, setting))
            else:
                self._blocks[key] = self._checked(effect, joint)
        return self._blocks[key]

    def setting_block(self, name: str, setting) -> np.ndarray:
        """The columns of effect ``name`` at ``setting``, not cached (a setting search).

        Where the effect's columns are linear in its auxiliary signals (a lag's produced
        minus commanded input times functions of the state), they are composed from one
        column set per auxiliary channel, computed once: a setting then costs its signals,
        not a pass of the effect's terms over the log. Linearity is checked against the
        direct columns at the first setting asked for.
        """
        key = (name, setting)
        if key in self._blocks:
            return self._blocks[key]
        effect = self._effect(name)
        joint = self._joint.get(key)
        if joint is not None:
            return self._checked(effect, joint)
        aux = self.aux(effect, setting)
        basis = self._aux_basis(effect)
        if basis is None:
            return self.columns(effect, aux)
        z = centred_mean(aux, self.smoothing)  # a column-wise filter
        k0, k1 = int(self.keep[0]), int(self.keep[-1]) + 1
        z = z[k0:k1] if k1 - k0 == self.keep.size else z[self.keep]  # a view where it can
        a = basis[0].copy()
        for k, (cols, part) in enumerate(basis[1:]):
            a[:, cols] += z[:, k : k + 1] * part
        if not self._linear_checked.get(name):
            direct = self._regress(_term_features(effect.terms), [aux])[0][self.keep]
            scale = max(float(np.max(np.abs(direct), initial=0.0)), 1e-300)
            if not np.max(np.abs(a - direct), initial=0.0) <= 1e-9 * scale:
                self._bases[name] = None  # not linear in its signals: the direct columns
                return self._checked(effect, direct, kept=True)
            self._linear_checked[name] = True
        return self._checked(effect, a, kept=True)

    def _aux_basis(self, effect: Effect):
        """``[A(0), (cols_1, A(e_1) - A(0) on cols_1), ...]`` on the kept rows: the effect's
        unchecked columns with its auxiliary signals zero, and for each channel the columns
        it enters with what a unit signal adds to them (``None`` without signals)."""
        if effect.name not in self._bases:
            if not effect.n_aux:
                self._bases[effect.name] = None
            else:
                m, k = self.signals.t.shape[0], effect.n_aux
                feats = _term_features(effect.terms)
                zero = self._regress(feats, [np.zeros((m, k))])[0][self.keep]
                parts = []
                for i in range(k):
                    unit = self._regress(feats, [np.eye(k)[[i] * m]])[0][self.keep] - zero
                    cols = np.flatnonzero(np.any(unit != 0, axis=0))
                    part = unit[:, cols]
                    if cols.size and np.array_equal(cols, np.arange(cols[0], cols[-1] + 1)):
                        cols = slice(int(cols[0]), int(cols[-1]) + 1)  # a view, not a gather
                    parts.append((cols, part))
                self._bases[effect.name] = [zero, *parts]
        return self._bases[effect.name]

    def _effect(self, name):
        return next(e for e in self.effects if e.name == name)

    def reversed_block(self, effect: Effect, setting) -> np.ndarray:
        """The effect's columns with its auxiliary signals computed on the flight run
        backwards in time (an anticipating filter; the causality check)."""
        aux = self.aux(effect, setting, signals=reversed_signals(self.signals))[::-1]
        return self.columns(effect, np.ascontiguousarray(aux))

    @property
    def parts(self) -> tuple:
        """The single flights the rows come from (one here; see :class:`FlightSetRows`)."""
        return (self,)

    def design(self, eq: int, spec: dict, override: dict | None = None):
        """Columns of equation ``eq`` (0-based) for a model ``{effect name: setting}``.

        ``override`` maps effect names to ready columns (used by the causality check).
        Returns ``(A, labels)`` with labels ``("paper", index)`` or ``(effect, term index)``.
        """
        cols = [self.paper[:, self.mask[:, eq]]]
        labels = [("paper", int(i)) for i in np.flatnonzero(self.mask[:, eq])]
        for eff in self.effects:
            if eff.name not in spec:
                continue
            idx = [i for i, q in enumerate(eff.equations) if eq + 1 in q]
            if idx:
                if override and eff.name in override:
                    block = override[eff.name]
                else:
                    block = self.block(eff, spec[eff.name])
                cols.append(block[:, idx])
                labels += [(eff.name, i) for i in idx]
        return np.concatenate(cols, axis=1), labels


def _stacked_builds(builds):
    """``setting -> columns`` of several flights' builds, stacked in flight order."""

    def build(setting):
        return np.concatenate([b(setting) for b in builds], axis=0)

    return build


def flight_duration(flight: Flight) -> float:
    """The time a flight covers: its samples times its median step (s)."""
    t = np.asarray(flight.t)
    return float(t.shape[0] * np.median(np.diff(t)))


def check_duration(flights, what: str) -> None:
    """``ValueError`` unless the flights together cover :data:`MIN_DURATION` seconds."""
    total = sum(flight_duration(f) for f in flights)
    if total < MIN_DURATION:
        t = np.asarray(flights[0].t)
        rate = 1.0 / float(np.median(np.diff(t)))
        many = f"{len(flights)} flights, " if len(flights) > 1 else ""
        raise ValueError(
            f"{what} covers {total:.3g} s ({many}{sum(f.t.shape[0] for f in flights)} samples "
            f"at {rate:.4g} Hz); the workflow needs at least {MIN_DURATION:g} s of flight in "
            "total, in one flight or several (its slowly varying force check resolves the "
            "residual below 2 Hz): give a longer log or several flights of the same vehicle."
        )


def as_flights(data, what: str) -> list[Flight]:
    """The single quadcopter flights of a flight, a batched flight, a list, a
    :class:`~sindyjax.FlightSet` or log paths, each checked (:func:`as_flight`)."""
    if isinstance(data, (str, os.PathLike)):
        data = [data]
    if isinstance(data, FlightSet) or (isinstance(data, Flight) and np.ndim(data.t) == 2):
        data = flight_segments(data)
    if isinstance(data, Flight):
        return [as_flight(data, what, min_samples=3)]
    if not isinstance(data, (list, tuple)) or not data:
        raise ValueError(
            f"{what} must be a sindyjax.Flight, a list of flights, a FlightSet or log path(s); "
            f"got {type(data).__name__}."
        )
    many = len(data) > 1
    return [
        as_flight(f, f"{what} {i}" if many else what, min_samples=3) for i, f in enumerate(data)
    ]


def joined_flight(flights) -> Flight:
    """One flight for reporting: the flights one after the other on one clock (each shifted
    to start one step after the previous one ends). Rows, filters and simulations never run
    across the joins; only the report's time axis and the regime masks use it."""
    if len(flights) == 1:
        return flights[0]
    ts, t0 = [], 0.0
    for f in flights:
        t = np.asarray(f.t)
        dt = float(np.median(np.diff(t)))
        ts.append(t - t[0] + t0)
        t0 = ts[-1][-1] + dt

    def cat(name):
        parts = [getattr(f, name) for f in flights]
        if any(p is None for p in parts):
            return None
        return np.concatenate([np.asarray(p) for p in parts])

    return Flight(np.concatenate(ts), cat("x"), cat("beta"), cat("u"), cat("dx"))


def flight_rows(flights, effects, rotor_radius, use_derivatives, burn_in=0.0):
    """:class:`FlightRows` of one flight, :class:`FlightSetRows` of several."""
    if len(flights) == 1:
        return FlightRows(flights[0], effects, rotor_radius, use_derivatives, burn_in)
    return FlightSetRows(flights, effects, rotor_radius, use_derivatives, burn_in)


def _parts(flights, options, smoothing) -> list[FlightRows]:
    """Each flight's own rows (at least 2 after its burn-in), the flight named on error."""
    parts = []
    for i, f in enumerate(flights):
        try:
            parts.append(FlightRows(f, *options, smoothing=smoothing, min_rows=2))
        except ValueError as err:
            raise ValueError(f"flight {i}: {err}") from None
    return parts


class FlightSetRows(FlightRows):
    """Regression rows of several flights of one vehicle: each flight's rows, stacked.

    Every flight's rows are built on its own (:class:`FlightRows`): no difference row, filter
    (a lag's state), smoother or burn-in runs across two flights. A lag filter starts each
    flight from its own commands. The smoother the states were found to have seen is
    estimated once, on all flights' rows (:func:`sindyjax.discrepancy.settled_smoothing`
    with the flights as segments). Derivative rows are used when every flight logs ``dx``.
    The report's time axis is the flights one after the other (:func:`joined_flight`).

    Attributes (besides :class:`FlightRows`'): ``parts``, the flights' own rows;
    ``segments``, the row count of each.
    """

    def __init__(self, flights, effects, rotor_radius, use_derivatives, burn_in=0.0):
        steps = [float(np.median(np.diff(np.asarray(f.t)))) for f in flights]
        if max(steps) > 1.01 * min(steps):
            rates = ", ".join(f"{1 / s:.4g}" for s in steps)
            raise ValueError(
                f"the flights are sampled at different rates ({rates} Hz): resample them onto "
                "one rate (the gap's windows and the smoother are in samples)."
            )
        use = use_derivatives and all(f.dx is not None for f in flights)
        self.effects = tuple(effects)
        self.mode = "derivatives" if use else "integral"
        options = (self.effects, rotor_radius, use, burn_in)
        parts = _parts(flights, options, "defer")
        self.smoothing, self.smoothing_gain = 1, 0.0
        if self.mode == "integral":
            a = np.concatenate([p.raw[0] for p in parts])
            b = np.concatenate([p.raw[1] for p in parts])
            finite = np.all(np.isfinite(a), axis=0)
            sizes = tuple(p.raw[1].shape[0] for p in parts)
            # One setting for every flight: each family's columns stacked over the flights.
            families = [
                (grid, _stacked_builds([p.setting_families()[k][1] for p in parts]))
                for k, (grid, _) in enumerate(parts[0].setting_families())
            ]
            self.smoothing, self.smoothing_gain = settled_smoothing(
                a[:, finite], b, families, segments=sizes
            )
        if self.smoothing > 1:
            parts = _parts(flights, options, self.smoothing)
        for p in parts:
            p.__dict__.pop("raw", None)
        self._parts = tuple(parts)
        self.flight = joined_flight(flights)
        offsets = np.cumsum([0] + [f.t.shape[0] for f in flights])
        self.keep = np.concatenate([p.keep + o for p, o in zip(parts, offsets, strict=False)])
        self.t_rows = np.asarray(self.flight.t)[self.keep]
        self.segments = tuple(p.rows for p in parts)
        self.mask = paper_mask()
        self.slow = None
        self._restack()
        if self.rows < 100:
            raise ValueError(
                f"burn_in = {burn_in} s leaves {self.rows} regression rows over "
                f"{len(parts)} flights; at least 100 are needed."
            )

    def _restack(self):
        self.paper = np.concatenate([p.paper for p in self._parts])
        self.b = np.concatenate([p.b for p in self._parts])
        self.rows, self.n_eq = self.b.shape
        self.folds = cv_folds(self.rows)
        self.scale = np.sqrt(np.mean(self.b**2, axis=0))
        self._blocks = {}

    @property
    def parts(self) -> tuple:
        """Each flight's own :class:`FlightRows`."""
        return self._parts

    @property
    def signals(self):
        raise AttributeError(
            "a set of flights has no single signal record: use each of .parts' signals."
        )

    def remove_slow(self, cutoff_hz: float) -> int:
        """Each flight's own slowly varying functions partialled out (a block-diagonal
        nuisance: a gust does not continue from one flight into the next); returns the
        total dimension."""
        k = sum(p.remove_slow(cutoff_hz) for p in self._parts)
        self._restack()
        self.slow = k or None
        return k

    def widened(self, cutoff_hz: float, through: Effect) -> FlightSetRows:
        """A copy with each flight's rows widened (:meth:`FlightRows.widened`)."""
        new = copy.copy(self)
        new._parts = tuple(p.widened(cutoff_hz, through) for p in self._parts)
        new._restack()
        new.slow = sum(int(p.slow.shape[1]) for p in new._parts if p.slow is not None) or None
        return new

    def _stack(self, method, effect, setting):
        return np.concatenate([getattr(p, method)(effect, setting) for p in self._parts])

    def block(self, effect: Effect, setting) -> np.ndarray:
        """The effect's columns at ``setting`` on every flight's rows (cached)."""
        key = (effect.name, setting)
        if key not in self._blocks:
            self._blocks[key] = self._stack("block", effect, setting)
        return self._blocks[key]

    def setting_block(self, name: str, setting) -> np.ndarray:
        """The columns of effect ``name`` at ``setting``, not cached (a setting search)."""
        key = (name, setting)
        if key in self._blocks:
            return self._blocks[key]
        return self._stack("setting_block", name, setting)

    def reversed_block(self, effect: Effect, setting) -> np.ndarray:
        """Each flight's anticipating-filter columns (the causality check), stacked."""
        return self._stack("reversed_block", effect, setting)

    def aux(self, effect, setting, for_simulation=False, signals=None):
        """Not defined on a set: a filter's signals are each flight's own (``.parts``)."""
        raise TypeError("aux signals are per flight: use each of .parts' aux.")

    def columns(self, effect, aux):
        """Not defined on a set: columns come from each flight's own signals (``.parts``)."""
        raise TypeError("columns are per flight: use each of .parts' columns.")
