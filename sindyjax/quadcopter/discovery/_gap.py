"""The simulation gap: short-horizon open-loop simulation error of a model on a flight.

From the logged state at the start of every window of ``horizon`` seconds, the model is
simulated under the logged (held) inputs by RK4; the error of the dynamic states x7..x12, each
divided by its standard deviation over the flight, is averaged in the root-mean-square sense
over windows, samples and states. 1.0 means "as large as the signal"; 0 is a perfect model.
One jitted, vmapped simulation per catalogue and window shape.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from ... import _jit
from ...discrepancy import call_terms
from ...model import _gap as gap
from ...model._gap import window_simulator
from .._library import paper_theta

__all__ = ["full_features", "pooled_gap", "simulation_gap"]

DYNAMIC_STATES = tuple(range(6, 12))  # 0-based x7..x12


def full_features(effects: tuple):
    """Pointwise features ``(x, z) -> (q,)``: the paper's 16 then every effect's terms.

    ``z`` is beta, then each effect's aux. An effect whose terms do not give one value per term
    name is a ``ValueError`` when the features are traced (its columns would shift the rest).
    """
    offsets = []
    off = 4
    for e in effects:
        offsets.append((off, off + e.n_aux))
        off += e.n_aux

    def catalogue_features(x, z):
        beta = z[:4]
        parts = [paper_theta(x, beta)]
        for e, (a, b) in zip(effects, offsets, strict=True):
            terms = jnp.asarray(call_terms(e, x, beta, z[a:b]))
            k = len(e.term_names)
            if terms.shape != (k,):
                raise ValueError(
                    f"effect {e.name!r}: terms must return {k} values per sample (one per "
                    f"term name); got {terms.shape}."
                )
            parts.append(terms)
        return jnp.concatenate(parts)

    return catalogue_features


def features_key(effects: tuple) -> tuple:
    """What :func:`full_features` of ``effects`` depends on: each effect's terms function,
    term names and aux count (the key of its programs kept on disk, see
    ``sindyjax/cli/_programs.py``)."""
    return tuple((e.terms, e.term_names, e.n_aux) for e in effects)


@functools.lru_cache(maxsize=16)
def _window_simulator(effects: tuple, horizon: int, substeps: int):
    # The generic window simulation (sindyjax.model._gap) on the catalogue's features, its
    # program kept on disk by the command line's cache under the catalogue's key.
    key = (features_key(effects), horizon, substeps)
    return window_simulator(full_features(effects), horizon, substeps, jit=_jit.jit(key=key))


def simulation_gap(
    xis: Sequence[np.ndarray],
    effects: tuple,
    x: np.ndarray,
    z: np.ndarray,
    t: np.ndarray,
    horizon: float = 0.25,
    substeps: int = 2,
    first: int = 0,
    scale: np.ndarray | None = None,
    states=DYNAMIC_STATES,
):
    """Short-horizon simulation error of several coefficient sets on one flight.

    The quadcopter's form of :func:`sindyjax.model.simulation_gap`: the models are the
    catalogue's features (the paper's 16 columns, then the terms of ``effects``) times
    ``xis``, the inputs are beta then each effect's aux, and the gap averages x7..x12.

    Args:
        xis: coefficient matrices ``(q, 12)`` on the full catalogue features (paper's 16, then
            the terms of ``effects``).
        effects: the effects whose terms follow the paper's columns.
        x: logged states ``(m, 12)``; z: held inputs ``(m, p)`` (beta, then aux); t: ``(m,)``.
        horizon: window length in s; substeps: RK4 steps per sample interval; first: index
            of the first window's start; scale: each state's normalisation ``(12,)``
            (default: its standard deviation over this flight); states: the 0-based states
            the gap averages (default x7..x12).

    Returns:
        ``(gaps (k,), per_state (k, 12), sims (k, w, H, 12), logged (w, H, 12), starts)``: the
        gap of each coefficient set (see the module docstring), the per-state normalised RMS
        errors, the simulated windows and the logged ones.
    """
    effects = tuple(effects)
    return gap.simulation_gap(
        full_features(effects),
        xis,
        x,
        z,
        t,
        horizon,
        substeps=substeps,
        first=first,
        scale=scale,
        states=states,
        simulator=lambda h: _window_simulator(effects, h, substeps),
    )


def pooled_gap(xis, effects: tuple, segments, horizon: float, states, substeps: int = 2):
    """:func:`sindyjax.model.pooled_gap` on the catalogue's features: several flights'
    ``(x, z, t, first)``, every state on the set's scale."""
    effects = tuple(effects)
    return gap.pooled_gap(
        full_features(effects),
        xis,
        segments,
        horizon,
        substeps=substeps,
        states=states,
        simulator=lambda h: _window_simulator(effects, h, substeps),
    )
