"""Named, composable candidate-function libraries Theta(x, u).

A :class:`Library` maps one sample ``(x, u)`` to a vector of ``q`` candidate values and carries
a printable name for each. Libraries compose with ``+`` (concatenate the candidates) and ``*``
(all pairwise products), and evaluate on a whole trajectory ``(m, n)`` at once, so the same
object serves a quadcopter, a Lorenz system or a user's own model.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp

from .._typing import Array, Float

__all__ = [
    "Library",
    "custom_library",
    "fourier_library",
    "identity_library",
    "polynomial_library",
]


def _default_names(n_states: int, n_inputs: int) -> tuple[str, ...]:
    return tuple(f"x{i + 1}" for i in range(n_states)) + tuple(f"u{i + 1}" for i in range(n_inputs))


class Library(eqx.Module):
    """A library of candidate functions with printable names.

    Attributes:
        fn: ``fn(x, u) -> (q,)`` for one sample, ``x`` of shape ``(n,)`` and ``u`` of shape
            ``(p,)`` (``p`` may be 0).
        names: the ``q`` candidate names, used by :meth:`sindyjax.SINDyModel.equations`.
    """

    fn: Callable = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)

    @property
    def n_features(self) -> int:
        """Number of candidate functions ``q``."""
        return len(self.names)

    def evaluate_one(self, x: Float[Array, " n"], u: Float[Array, " p"] | None = None):
        """Candidate values ``(q,)`` at one sample."""
        x = jnp.asarray(x)
        u = jnp.zeros((0,), x.dtype) if u is None else jnp.asarray(u)
        return self.fn(x, u)

    def __call__(
        self, x: Float[Array, "m n"], u: Float[Array, "m p"] | None = None
    ) -> Float[Array, "m q"]:
        """Evaluate the library on ``m`` samples.

        Args:
            x: states ``(m, n)`` (or ``(n,)`` for one sample).
            u: inputs ``(m, p)`` (or ``(p,)``), optional.

        Returns:
            ``Theta`` of shape ``(m, q)`` (or ``(q,)`` for one sample).

        Raises:
            ValueError: if ``x`` and ``u`` have different numbers of samples.
        """
        x = jnp.asarray(x)
        if x.ndim == 1:
            return self.evaluate_one(x, u)
        if x.ndim != 2:
            raise ValueError(f"x must have shape (m, n) or (n,); got {x.shape}.")
        if u is None:
            u = jnp.zeros((x.shape[0], 0), x.dtype)
        u = jnp.asarray(u)
        if u.ndim != 2 or u.shape[0] != x.shape[0]:
            raise ValueError(
                f"u must have shape (m, p) with m = {x.shape[0]} samples like x; got {u.shape}."
            )
        return jax.vmap(self.fn)(x, u)

    def __add__(self, other: Library) -> Library:
        if not isinstance(other, Library):
            return NotImplemented
        fa, fb = self.fn, other.fn
        return Library(lambda x, u: jnp.concatenate([fa(x, u), fb(x, u)]), self.names + other.names)

    def __mul__(self, other: Library) -> Library:
        """All pairwise products ``a_i * b_j`` (tensor product library)."""
        if not isinstance(other, Library):
            return NotImplemented
        fa, fb = self.fn, other.fn
        names = tuple(f"{a} {b}" for a in self.names for b in other.names)
        return Library(lambda x, u: jnp.outer(fa(x, u), fb(x, u)).reshape(-1), names)

    def __repr__(self) -> str:
        return f"Library({self.n_features} candidates: {', '.join(self.names)})"


def _variables(x, u, which):
    z = jnp.concatenate([x, u])
    return z if which is None else z[jnp.asarray(which)]


def polynomial_library(
    degree: int,
    n_states: int,
    n_inputs: int = 0,
    *,
    include_bias: bool = True,
    variables: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
) -> Library:
    """All monomials up to ``degree`` in the chosen variables (PySINDy's ordering).

    Args:
        degree: the highest total degree (>= 1).
        n_states: ``n``, the length of ``x``.
        n_inputs: ``p``, the length of ``u``.
        include_bias: include the constant candidate ``1``.
        variables: 0-based indices into ``concat(x, u)`` to build monomials of (default: all).
        names: names of all ``n + p`` variables (default ``x1..xn, u1..up``).

    Returns:
        The library; candidates ordered by degree, then lexicographically
        (``1, x1, x2, x1^2, x1 x2, x2^2, ...``).
    """
    if degree < 1:
        raise ValueError(f"degree must be at least 1; got {degree}.")
    all_names = tuple(names) if names is not None else _default_names(n_states, n_inputs)
    if len(all_names) != n_states + n_inputs:
        raise ValueError(f"names must have {n_states + n_inputs} entries; got {len(all_names)}.")
    idx = list(range(n_states + n_inputs)) if variables is None else list(variables)
    var_names = [all_names[i] for i in idx]
    combos = [()] if include_bias else []
    for d in range(1, degree + 1):
        combos += list(itertools.combinations_with_replacement(range(len(idx)), d))

    def term_name(c):
        if not c:
            return "1"
        parts = []
        for v in sorted(set(c)):
            k = c.count(v)
            parts.append(var_names[v] if k == 1 else f"{var_names[v]}^{k}")
        return " ".join(parts)

    exps = jnp.asarray([[c.count(v) for v in range(len(idx))] for c in combos], dtype=float)

    def fn(x, u):
        z = _variables(x, u, idx)
        return jnp.prod(z[None, :] ** exps, axis=1)

    return Library(fn, tuple(term_name(c) for c in combos))


def fourier_library(
    n_frequencies: int,
    n_states: int,
    n_inputs: int = 0,
    *,
    variables: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
) -> Library:
    """``sin(k z_i)`` and ``cos(k z_i)`` for ``k = 1..n_frequencies`` and each chosen variable."""
    if n_frequencies < 1:
        raise ValueError(f"n_frequencies must be at least 1; got {n_frequencies}.")
    all_names = tuple(names) if names is not None else _default_names(n_states, n_inputs)
    idx = list(range(n_states + n_inputs)) if variables is None else list(variables)
    out_names = []
    for i in idx:
        for k in range(1, n_frequencies + 1):
            arg = all_names[i] if k == 1 else f"{k} {all_names[i]}"
            out_names += [f"sin({arg})", f"cos({arg})"]
    ks = jnp.arange(1, n_frequencies + 1, dtype=float)

    def fn(x, u):
        z = _variables(x, u, idx)
        kz = z[:, None] * ks[None, :]
        return jnp.stack([jnp.sin(kz), jnp.cos(kz)], axis=-1).reshape(-1)

    return Library(fn, tuple(out_names))


def identity_library(
    n_states: int, n_inputs: int = 0, *, names: Sequence[str] | None = None
) -> Library:
    """The variables themselves, ``x1..xn, u1..up``."""
    all_names = tuple(names) if names is not None else _default_names(n_states, n_inputs)
    return Library(lambda x, u: jnp.concatenate([x, u]), all_names)


def custom_library(functions: Sequence[Callable], names: Sequence[str]) -> Library:
    """A library from scalar functions ``f(x, u) -> ()``, one per candidate.

    Example:
        >>> lib = custom_library([lambda x, u: x[0] * u[0]], ["x1 u1"])
    """
    functions = tuple(functions)
    names = tuple(names)
    if len(functions) != len(names):
        raise ValueError(f"got {len(functions)} functions but {len(names)} names.")
    if not functions:
        raise ValueError("a library needs at least one candidate function.")
    return Library(lambda x, u: jnp.stack([jnp.asarray(f(x, u)) for f in functions]), names)
