"""The catalogue of named physical effects and its registry.

Built-in effects (:mod:`._builtin`) use the names of :class:`sindyjax.quadcopter.Effects`
(:data:`sindyjax.quadcopter.EFFECT_NAMES`); register your own with :func:`register_effect`::

    import jax.numpy as jnp
    import sindyjax as sj

    sj.discrepancy.register_effect(sj.discrepancy.Effect(
        name="vertical_linear_drag",
        term_names=("x9",),
        equations=((9,),),
        terms=lambda x, beta, aux: x[8:9],
        description="drag on the vertical velocity only",
        interpret=lambda c, nominal, setting: {"k_z": (-c[("x9", 9)][0], c[("x9", 9)][1], "1/s")},
        plausible={"k_z": (0.0, 5.0)},
    ))
"""

from __future__ import annotations

import warnings

from ...discrepancy import Effect
from .._params import EFFECT_ALIASES
from ._builtin import BUILTIN_EFFECTS
from ._signals import Nominal, Signals

__all__ = [
    "Effect",
    "Signals",
    "Nominal",
    "register_effect",
    "unregister_effect",
    "get_effect",
    "catalogue",
    "BUILTIN_EFFECTS",
]

_REGISTRY: dict[str, Effect] = {e.name: e for e in BUILTIN_EFFECTS}


def register_effect(effect: Effect, *, replace: bool = False) -> Effect:
    """Add an effect to the catalogue used by :func:`sindyjax.discover` by default.

    Args:
        effect: the :class:`Effect`.
        replace: allow replacing an effect of the same name.

    Returns:
        The effect (so this can be used as ``my = register_effect(Effect(...))``).

    Raises:
        ValueError: if it is not an :class:`Effect` or the name is taken and ``replace`` is
            false.
    """
    if not isinstance(effect, Effect):
        raise ValueError(f"register_effect expects an Effect; got {type(effect).__name__}.")
    if effect.name in _REGISTRY and not replace:
        raise ValueError(
            f"an effect named {effect.name!r} is already registered; pass replace=True or "
            "choose another name."
        )
    _REGISTRY[effect.name] = effect
    return effect


def unregister_effect(name: str) -> None:
    """Remove a registered effect by name (built-ins included)."""
    if name not in _REGISTRY:
        raise ValueError(f"no effect named {name!r}; registered: {sorted(_REGISTRY)}.")
    del _REGISTRY[name]


def get_effect(name: str | Effect) -> Effect:
    """The registered effect called ``name`` (an :class:`Effect` is returned as is)."""
    if isinstance(name, Effect):
        return name
    if name in EFFECT_ALIASES and name not in _REGISTRY:
        warnings.warn(
            f"effect name {name!r} is deprecated; use {EFFECT_ALIASES[name]!r}.",
            DeprecationWarning,
            stacklevel=2,
        )
        name = EFFECT_ALIASES[name]
    if name not in _REGISTRY:
        raise ValueError(f"unknown effect {name!r}; registered effects: {sorted(_REGISTRY)}.")
    return _REGISTRY[name]


def catalogue() -> tuple[Effect, ...]:
    """The registered effects, built-ins first, then user effects in registration order."""
    return tuple(_REGISTRY.values())
