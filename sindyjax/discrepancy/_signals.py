"""Effects whose columns need the logged signals: held auxiliary signals at a setting.

A pointwise effect's terms are functions of one sample, ``terms(x, u)``. Some physics is
not: an actuator lag acts through a filter of the inputs' past, a transport delay through
the input some time ago, and the filter's time constant (the effect's *setting*) enters the
columns nonlinearly. Such an :class:`~sindyjax.discrepancy.Effect` declares ``aux(signals,
setting) -> (m, n_aux)``, NumPy preprocessing of one segment's logged signals
(:class:`SegmentSignals`), and terms ``terms(x, u, aux)``; the engine asks for its columns
at each setting a profile search visits (:class:`ComputedRows`), built by the same row
form, smoother and row trimming as every other column.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from ._effect import Effect, call_terms
from ._rows import GivenRows

__all__ = ["ComputedRows", "SegmentSignals", "aux_signals", "effect_features"]


@dataclasses.dataclass(frozen=True)
class SegmentSignals:
    """The logged signals of one segment (flight) that an effect's ``aux`` may read.

    Attributes:
        t: sample times ``(m,)`` in s.
        x: states ``(m, n)``.
        u: inputs ``(m, p)``, each held from its sample to the next.
        interval_average: the regression rows are integrals over sample intervals (data
            without logged derivatives), so a held signal should be each interval's mean,
            not its value at the interval's start.
        for_simulation: the signals feed the simulation gap's windows, which hold each
            sample's value over its interval (interval means serve best).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    interval_average: bool = False
    for_simulation: bool = False


def segment_signals(flight, interval_average: bool, for_simulation: bool = False):
    """A :class:`SegmentSignals` of one :class:`~sindyjax.Flight` (host arrays)."""
    return SegmentSignals(
        np.asarray(flight.t, float),
        np.asarray(flight.x, float),
        np.asarray(flight.beta, float),
        interval_average,
        for_simulation,
    )


def aux_signals(effect: Effect, signals: SegmentSignals, setting) -> np.ndarray:
    """The effect's held auxiliary signals ``(m, n_aux)`` at ``setting``, checked.

    Raises:
        ValueError: when ``aux`` returns the wrong shape or a non-finite value.
    """
    m = signals.t.shape[0]
    a = np.asarray(effect.aux(signals, setting), float)
    if a.shape != (m, effect.n_aux):
        raise ValueError(
            f"effect {effect.name!r}: aux must return (m, n_aux) = ({m}, {effect.n_aux}) for a "
            f"segment of {m} samples; got {a.shape}."
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(
            f"effect {effect.name!r}: aux returned NaN or inf at setting {setting!r}; check its "
            "filter on this segment (a time constant of 0, a division by a zero input)."
        )
    return a


def effect_features(effect: Effect, p: int) -> Callable:
    """Pointwise ``(x, z) -> (k,)`` of an aux effect: ``terms(x, z[:p], z[p:])``."""

    def fn(x, z):
        return jnp.asarray(call_terms(effect, x, z[:p], z[p:]), x.dtype).reshape(-1)

    return fn


class ComputedRows(GivenRows):
    """:class:`GivenRows` plus candidates whose columns are computed at a setting.

    Args:
        theta, target, mask, blocks, block_size, t_rows, segments: as :class:`GivenRows`
            (``blocks``: the pointwise candidates).
        computed: ``{name: (columns(setting) -> (r, k), [1-based equations of each
            column])}``; ``columns`` builds the candidate's rows at a setting.
        seeds: ``{name: setting}`` used where a model names the candidate without a setting.
        order: every candidate's name in the catalogue's order.
    """

    def __init__(self, theta, target, mask, blocks, block_size, computed, seeds, order, **kw):
        super().__init__(theta, target, mask, blocks, block_size, **kw)
        self.computed, self.seeds, self.order = dict(computed), dict(seeds), tuple(order)
        self._cache: dict = {}

    def remove_slow(self, cutoff_hz: float) -> int:
        """As :meth:`GivenRows.remove_slow`; computed columns are projected as they are
        built."""
        self._cache.clear()
        return super().remove_slow(cutoff_hz)

    def setting_block(self, name: str, setting) -> np.ndarray:
        """The columns of candidate ``name`` at ``setting`` (not cached: a setting search)."""
        key = (name, setting)
        if key in self._cache:
            return self._cache[key]
        a = np.asarray(self.computed[name][0](setting), float)
        if a.shape[0] != self.rows:
            raise ValueError(
                f"candidate {name!r}: its columns have {a.shape[0]} rows, the other columns "
                f"{self.rows}."
            )
        if self.slow is not None:
            a = a - self.slow @ (self.slow.T @ a)
        return a

    def block(self, name: str, setting) -> np.ndarray:
        """The columns of candidate ``name`` at ``setting`` (cached)."""
        key = (name, setting)
        if key not in self._cache:
            self._cache[key] = self.setting_block(name, setting)
        return self._cache[key]

    def columns_of(self, name: str, spec: dict) -> np.ndarray:
        """The candidate's columns in the model ``spec`` (at its seed when not in it)."""
        if name in self.blocks:
            return self.blocks[name][0]
        return self.block(name, spec.get(name, self.seeds[name]))

    def design(self, eq, spec, override=None):
        """Columns of equation ``eq`` (0-based) for the candidates in ``spec`` (computed ones
        at their setting in ``spec``, or from ``override``), with labels as
        :meth:`GivenRows.design`."""
        cols = [self.paper[:, self.mask[:, eq]]]
        labels = [("paper", int(i)) for i in np.flatnonzero(self.mask[:, eq])]
        for name in self.order:
            if name not in spec:
                continue
            eqs = self.blocks[name][1] if name in self.blocks else self.computed[name][1]
            idx = [i for i, q in enumerate(eqs) if eq + 1 in q]
            if not idx:
                continue
            if override and name in override:
                a = override[name]
            elif name in self.blocks:
                a = self.blocks[name][0]
            else:
                s = spec[name]
                a = self.block(name, self.seeds[name] if s is None else s)
            cols.append(a[:, idx])
            labels += [(name, i) for i in idx]
        return np.concatenate(cols, axis=1), labels
