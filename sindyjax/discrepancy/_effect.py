"""The :class:`Effect` type: a named physical effect as candidate terms with a physical reading.

An :class:`Effect` is a small library of candidate terms, each allowed in a few of the paper's
equations (1-based, x1'..x12'), plus an optional per-flight preprocessing (``aux``) for terms
that need the time history (a filtered input) or the rotor speeds, an optional nonlinear
setting (the motor time constant) polished continuously inside its ``setting_bounds``, a
physical reading of the fitted coefficients and the physically possible range of each reading
(``plausible``). Term functions are pointwise: ``terms(x (12,), beta (4,), aux (n_aux,)) ->
(k,)`` written with ``jax.numpy``; everything that depends on the time history goes into
``aux``, computed once per flight by ``aux(signals, setting) -> (m, n_aux)`` (NumPy) and held
between samples like the inputs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

__all__ = ["Effect", "Signals", "Nominal"]


@dataclasses.dataclass(frozen=True)
class Signals:
    """The logged signals an effect's ``aux`` preprocessing may use (NumPy arrays).

    Attributes:
        t: sample times ``(m,)`` in s.
        x: states ``(m, 12)``.
        beta: commanded inputs ``(m, 4)``.
        u: commanded rotor speeds ``(m, 4)`` in rad/s, or ``None``.
        rotor_radius: rotor radius in m (ground effect).
        interval_average: the regression rows are integrals over sample intervals (logs
            without derivatives), so held signals should be interval means, not sample values.
    """

    t: np.ndarray
    x: np.ndarray
    beta: np.ndarray
    u: np.ndarray | None
    rotor_radius: float
    interval_average: bool = False
    for_simulation: bool = False


@dataclasses.dataclass(frozen=True)
class Nominal:
    """Vehicle constants read off the refitted nominal model (for physical readings).

    Attributes:
        mass: ``1 / Xi(f10, eq 9)`` in kg.
        inertia: ``(I_xx, I_yy, I_zz)`` = ``1 / Xi(f11, 10), 1 / Xi(f13, 11), 1 / Xi(f15, 12)``.
        gravity: ``Xi(f1, eq 9)`` in m/s^2.
    """

    mass: float
    inertia: tuple[float, float, float]
    gravity: float
    mass_std: float = float("nan")
    inertia_std: tuple[float, float, float] = (float("nan"),) * 3
    gravity_std: float = float("nan")


@dataclasses.dataclass(frozen=True, eq=False)
class Effect:
    """A named physical effect: candidate terms and the equations they may enter.

    Attributes:
        name: catalogue name (unique in the registry).
        term_names: printable name of each candidate term.
        equations: for each term, the 1-based equations (x1'..x12') it may enter.
        terms: pointwise ``terms(x (12,), beta (4,), aux (n_aux,)) -> (k,)`` in ``jax.numpy``.
        n_aux: number of auxiliary held signals the terms read.
        aux: ``aux(signals: Signals, setting) -> (m, n_aux)`` NumPy preprocessing, or ``None``.
        settings: profile grid of a nonlinear setting (e.g. a time constant); each value is
            tried and the best (smallest residual) is kept. ``(None,)`` when there is none.
        setting_name: what the setting is, with its unit (for the report).
        needs_rotor_speeds: the terms need logged rotor speeds ``u``; without them the effect
            is reported as not testable.
        description: one line of physics.
        interpret: ``interpret(coefs, nominal, setting) -> {quantity: (value, std, unit)}``
            where ``coefs[(term_name, equation)] = (value, std)``; ``None`` for no reading.
        plausible: ``{quantity: (low, high)}``, the physically possible range of each reading
            of ``interpret``. A candidate whose reading lies outside by more than three
            standard deviations (or is not finite) is not named but ``rejected``.
        setting_bounds: ``(low, high)`` search range of a positive setting. The profile is
            minimised continuously inside it (grid ``settings`` only seed the search); a
            minimum or a 95% interval that reaches a bound is not a reading and the candidate
            is rejected. ``None``: the range of ``settings``.
        applicable: optional ``applicable(signals) -> reason | None``: why this flight cannot
            test the effect (e.g. it never came near the ground), or ``None``.
    """

    name: str
    term_names: tuple[str, ...]
    equations: tuple[tuple[int, ...], ...]
    terms: Callable
    n_aux: int = 0
    aux: Callable | None = None
    settings: tuple = (None,)
    setting_name: str = ""
    needs_rotor_speeds: bool = False
    description: str = ""
    interpret: Callable | None = None
    plausible: dict = dataclasses.field(default_factory=dict)
    setting_bounds: tuple[float, float] | None = None
    applicable: Callable | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"effect name must be an identifier-like string; got {self.name!r}.")
        object.__setattr__(self, "term_names", tuple(self.term_names))
        eqs = tuple(tuple(int(e) for e in ((q,) if np.isscalar(q) else q)) for q in self.equations)
        object.__setattr__(self, "equations", eqs)
        object.__setattr__(self, "settings", tuple(self.settings) or (None,))
        if len(self.term_names) == 0:
            raise ValueError(f"effect {self.name!r} needs at least one term.")
        if len(eqs) != len(self.term_names):
            raise ValueError(
                f"effect {self.name!r}: {len(self.term_names)} term names but {len(eqs)} "
                "equation lists; give one tuple of 1-based equations per term."
            )
        for q in eqs:
            if not q or any(e < 1 or e > 12 for e in q):
                raise ValueError(
                    f"effect {self.name!r}: equations must be non-empty lists of 1-based "
                    f"equation numbers in 1..12; got {q}."
                )
        if self.n_aux and self.aux is None:
            raise ValueError(f"effect {self.name!r}: n_aux = {self.n_aux} but no aux function.")
        if not callable(self.terms):
            raise ValueError(f"effect {self.name!r}: terms must be callable.")
        for q, rng in dict(self.plausible).items():
            if len(rng) != 2 or not rng[0] <= rng[1]:
                raise ValueError(
                    f"effect {self.name!r}: plausible[{q!r}] must be (low, high) with low <= "
                    f"high; got {rng}."
                )
        object.__setattr__(self, "plausible", dict(self.plausible))
        if len(self.settings) > 1 and not all(
            isinstance(v, (int, float)) and v > 0 for v in self.settings
        ):
            raise ValueError(
                f"effect {self.name!r}: settings must be positive numbers (the setting is "
                f"profiled in log scale); got {self.settings}."
            )
        if self.setting_bounds is None and len(self.settings) > 1:
            grid = [float(s) for s in self.settings]
            object.__setattr__(self, "setting_bounds", (min(grid), max(grid)))

    @property
    def effect_equations(self) -> tuple[int, ...]:
        """All equations the effect may enter (sorted, 1-based)."""
        return tuple(sorted({e for q in self.equations for e in q}))

    def implausible(self, physical: dict) -> str:
        """Why the readings ``{quantity: (value, std, unit)}`` are not physical ("" if they are)."""
        bad = []
        for q, (lo, hi) in self.plausible.items():
            if q not in physical:
                continue
            v, s, unit = physical[q]
            s = float(s) if s is not None and np.isfinite(s) else 0.0
            if not np.isfinite(v):
                bad.append(f"{q} is not finite")
            elif v < lo - 3 * s or v > hi + 3 * s:
                bad.append(
                    f"{q} = {v:.3g} +- {s:.2g} {unit} outside its physical range [{lo:g}, {hi:g}]"
                )
        return "; ".join(bad)
