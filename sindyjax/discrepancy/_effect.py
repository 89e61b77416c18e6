"""The :class:`Effect` type: a named physical effect as candidate terms with a physical reading.

An :class:`Effect` is a small library of candidate terms, each allowed in a few equations of
the system (1-based: ``1`` is ``x1'``), for any number of states and inputs. Its terms are
pointwise, ``terms(x (n,), u (p,)) -> (k,)`` written with ``jax.numpy``; an optional
``interpret`` turns the fitted coefficients into physical readings, each with the physically
possible range (``plausible``) that decides whether the effect may be named.

A system may add to that (the quadcopter's catalogue does, :mod:`sindyjax.quadcopter.discovery`):
a per-flight preprocessing ``aux`` for terms that need the time history (a filtered input),
read as a third argument ``terms(x, u, aux)``, and a nonlinear setting (a time constant)
polished continuously inside ``setting_bounds``.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable

import numpy as np

__all__ = ["Effect", "call_interpret", "call_terms", "implausible_with", "reading_order"]


@dataclasses.dataclass(frozen=True, eq=False)
class Effect:
    """A named physical effect: candidate terms and the equations they may enter.

    Attributes:
        name: catalogue name (unique in the registry).
        term_names: printable name of each candidate term.
        equations: for each term, the 1-based equations (``1`` for ``x1'``) it may enter.
        terms: pointwise ``terms(x (n,), u (p,)) -> (k,)`` in ``jax.numpy``; with ``aux``,
            ``terms(x, u, aux (n_aux,))``.
        n_aux: number of auxiliary held signals the terms read.
        aux: ``aux(signals, setting) -> (m, n_aux)`` NumPy preprocessing of the system's
            logged signals (the quadcopter passes its ``Signals``), or ``None``.
        settings: profile grid of a nonlinear setting (e.g. a time constant); each value is
            tried and the best (smallest residual) is kept. ``(None,)`` when there is none.
        setting_name: what the setting is, with its unit (for the report).
        needs_rotor_speeds: the terms need logged rotor speeds ``u``; without them the effect
            is reported as not testable.
        description: one line of physics.
        interpret: ``interpret(coefs) -> {quantity: (value, std, unit)}`` where
            ``coefs[(term_name, equation)] = (value, std)``; a system may pass more (the
            quadcopter calls ``interpret(coefs, nominal, setting)``). ``None``: no reading.
        plausible: ``{quantity: (low, high)}``, the physically possible range of each reading
            of ``interpret``. A candidate whose reading lies outside by more than three
            standard deviations (or is not finite) is not named but ``rejected``.
        setting_bounds: ``(low, high)`` search range of a positive setting. The profile is
            minimised continuously inside it (grid ``settings`` only seed the search); a
            minimum or a 95% interval that reaches a bound is not a reading and the candidate
            is rejected. ``None``: the range of ``settings``.
        applicable: optional ``applicable(signals) -> reason | None``: why this flight cannot
            test the effect (e.g. it never came near the ground), or ``None``.
        uses: names of other effects whose readings this one's ``interpret`` combines with
            its own (a wind read through a drag coefficient: the fitted coefficient is
            ``k w``). When any of them is in the model, ``interpret`` receives their readings
            as the keyword ``others={name: {quantity: (value, std, unit)}}``, and the
            readings it derives from them are judged by ``plausible`` like its own.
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
    uses: tuple[str, ...] = ()

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"effect name must be an identifier-like string; got {self.name!r}.")
        object.__setattr__(self, "term_names", tuple(self.term_names))
        eqs = tuple(tuple(int(e) for e in ((q,) if np.isscalar(q) else q)) for q in self.equations)
        object.__setattr__(self, "equations", eqs)
        object.__setattr__(self, "settings", tuple(self.settings) or (None,))
        object.__setattr__(self, "uses", tuple(str(u) for u in self.uses))
        if self.name in self.uses:
            raise ValueError(f"effect {self.name!r} cannot use its own readings (uses).")
        if len(self.term_names) == 0:
            raise ValueError(f"effect {self.name!r} needs at least one term.")
        if len(eqs) != len(self.term_names):
            raise ValueError(
                f"effect {self.name!r}: {len(self.term_names)} term names but {len(eqs)} "
                "equation lists; give one tuple of 1-based equations per term."
            )
        for q in eqs:
            if not q or any(e < 1 for e in q):
                raise ValueError(
                    f"effect {self.name!r}: equations must be non-empty lists of 1-based "
                    f"equation numbers; got {q}."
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


def _arity(fn) -> int:
    """Positional parameters ``fn`` takes (``inf`` for ``*args``)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return 3
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return 3
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in params)


def call_terms(effect: Effect | Callable, x, u, aux=None):
    """An effect's terms (or a terms function) at one sample, with or without the ``aux``
    argument it declares."""
    terms = effect.terms if isinstance(effect, Effect) else effect
    if _arity(terms) >= 3:
        return terms(x, u, x[:0] if aux is None else aux)
    return terms(x, u)


def call_interpret(effect: Effect, coefs: dict, *extra, others: dict | None = None):
    """``effect.interpret(coefs, *extra)`` with as many arguments as it takes; the readings
    ``others`` of the effects it ``uses`` (those in the model) go in as a keyword."""
    args = extra[: max(0, _arity(effect.interpret) - 1)]
    if effect.uses:
        used = {k: v for k, v in (others or {}).items() if k in effect.uses}
        return effect.interpret(coefs, *args, others=used)
    return effect.interpret(coefs, *args)


def implausible_with(effects, name: str, spec, readings: dict) -> str:
    """Why the candidate ``name`` is not physical ("" if it is): its own readings, then those
    of the effects in ``spec`` that read through it (a wind through a drag coefficient).
    ``readings``: ``{name: reading}`` of the trial model."""
    by_name = {e.name: e for e in effects}
    why = by_name[name].implausible(readings[name])
    for user in effects:
        if not why and user.name in spec and user.name != name and name in user.uses:
            bad = user.implausible(readings[user.name])
            why = f"with it, {user.name} reads {bad}" if bad else ""
    return why


def reading_order(effects) -> list:
    """``effects`` ordered so that every effect comes after those whose readings it uses."""
    names = {e.name for e in effects}
    done, out, pending = set(), [], list(effects)
    while pending:
        ready = [e for e in pending if all(u in done or u not in names for u in e.uses)]
        if not ready:
            cycle = ", ".join(e.name for e in pending)
            raise ValueError(f"effects {cycle} use each other's readings in a cycle (uses).")
        for e in ready:
            out.append(e)
            done.add(e.name)
            pending.remove(e)
    return out
