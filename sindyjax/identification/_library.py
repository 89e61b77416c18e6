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
import numpy as np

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


def _count(value, name: str, minimum: int) -> int:
    """A Python int ``>= minimum`` (ValueError, not TypeError, for 1.5, True, "2", ...)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}; got {value!r}.")
    return int(value)


def _same(a, b, what):
    if a is not None and b is not None and a != b:
        raise ValueError(
            f"cannot combine libraries built for {a} and {b} {what}: build both for the same "
            "state/input dimensions."
        )
    return a if a is not None else b


class Library(eqx.Module):
    """A library of candidate functions with printable names.

    Attributes:
        fn: ``fn(x, u) -> (q,)`` for one sample, ``x`` of shape ``(n,)`` and ``u`` of shape
            ``(p,)`` (``p`` may be 0).
        names: the ``q`` candidate names, used by :meth:`sindyjax.SINDyModel.equations`.
        n_states, n_inputs: the ``n`` and ``p`` the library was built for (``None``: any);
            checked against the data on every call.
        variables: names of the ``n + p`` variables the candidate names are written in.
        name_fn: ``name_fn(variables) -> names``, to rename the candidates for other variable
            names (:meth:`rename`); ``None`` for fixed names (e.g. a custom library).
    """

    fn: Callable = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    n_states: int | None = eqx.field(static=True, default=None)
    n_inputs: int | None = eqx.field(static=True, default=None)
    variables: tuple[str, ...] = eqx.field(static=True, default=())
    name_fn: Callable | None = eqx.field(static=True, default=None)

    @property
    def n_features(self) -> int:
        """Number of candidate functions ``q``."""
        return len(self.names)

    def rename(
        self, state_names: Sequence[str] | None = None, input_names: Sequence[str] | None = None
    ) -> Library:
        """The same candidates, named in other variable names (PySINDy's ``feature_names``).

        Libraries composed with ``+`` and ``*`` rename every part; a part with fixed names
        (a custom library) keeps them.

        Raises:
            ValueError: if the library's dimensions are known and the names do not match.
        """
        n, p = self.n_states, self.n_inputs
        old = self.variables or _default_names(n or 0, p or 0)
        sn = tuple(state_names) if state_names is not None else old[: n or 0]
        inn = tuple(input_names) if input_names is not None else old[n or 0 :]
        if n is not None and len(sn) != n:
            raise ValueError(f"the library has {n} states; got {len(sn)} state names {sn}.")
        if p is not None and input_names is not None and len(inn) != p:
            raise ValueError(f"the library has {p} inputs; got {len(inn)} input names {inn}.")
        variables = sn + inn
        if self.name_fn is None:
            return Library(self.fn, self.names, n, p, variables, None)
        return Library(self.fn, tuple(self.name_fn(variables)), n, p, variables, self.name_fn)

    def _check_columns(self, x, u):
        for what, expected, got, build in (
            ("states", self.n_states, x.shape[-1], "n_states"),
            ("inputs", self.n_inputs, u.shape[-1], "n_inputs"),
        ):
            if expected is not None and got != expected:
                raise ValueError(
                    f"this library was built for {expected} {what} but the data has {got} "
                    f"columns of {what}: build the library with {build}={got} or pass data "
                    f"with {expected} {what}."
                )

    def evaluate_one(self, x: Float[Array, " n"], u: Float[Array, " p"] | None = None):
        """Candidate values ``(q,)`` at one sample."""
        x = jnp.asarray(x)
        u = jnp.zeros((0,), x.dtype) if u is None else jnp.asarray(u)
        self._check_columns(x, u)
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
            ValueError: if ``x`` and ``u`` have different numbers of samples, or their columns
                do not match the library's ``n_states``/``n_inputs``.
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
        self._check_columns(x, u)
        return jax.vmap(self.fn)(x, u)

    def _combine(self, other: Library, fn, join) -> Library:
        n = _same(self.n_states, other.n_states, "states")
        p = _same(self.n_inputs, other.n_inputs, "inputs")
        variables = self.variables or other.variables
        fa = self.name_fn or (lambda v, names=self.names: names)
        fb = other.name_fn or (lambda v, names=other.names: names)
        has_fn = self.name_fn is not None or other.name_fn is not None

        def name_fn(v):
            return join(tuple(fa(v)), tuple(fb(v)))

        return Library(
            fn, join(self.names, other.names), n, p, variables, name_fn if has_fn else None
        )

    def __add__(self, other: Library) -> Library:
        """Concatenated candidates (PySINDy's ``lib_a + lib_b``); names of both parts kept."""
        if not isinstance(other, Library):
            return NotImplemented
        fa, fb = self.fn, other.fn
        return self._combine(
            other, lambda x, u: jnp.concatenate([fa(x, u), fb(x, u)]), lambda a, b: a + b
        )

    def __mul__(self, other: Library) -> Library:
        """All pairwise products ``a_i * b_j`` (tensor product library), named ``"a_i b_j"``."""
        if not isinstance(other, Library):
            return NotImplemented
        fa, fb = self.fn, other.fn
        return self._combine(
            other,
            lambda x, u: jnp.outer(fa(x, u), fb(x, u)).reshape(-1),
            lambda a, b: tuple(f"{i} {j}" for i in a for j in b),
        )

    def __repr__(self) -> str:
        return f"Library({self.n_features} candidates: {', '.join(self.names)})"


def _variables(x, u, which):
    z = jnp.concatenate([x, u])
    return z if which is None else z[jnp.asarray(which)]


def _dims(n_states, n_inputs, names, variables):
    n = _count(n_states, "n_states", 0)
    p = _count(n_inputs, "n_inputs", 0)
    if n + p == 0:
        raise ValueError("a library needs at least one variable (n_states + n_inputs >= 1).")
    all_names = tuple(names) if names is not None else _default_names(n, p)
    if len(all_names) != n + p:
        raise ValueError(
            f"names must have n_states + n_inputs = {n + p} entries; got {len(all_names)}."
        )
    idx = list(range(n + p)) if variables is None else list(variables)
    for i in idx:
        if isinstance(i, bool) or not isinstance(i, int | np.integer) or not 0 <= i < n + p:
            raise ValueError(
                f"variables must be 0-based indices into concat(x, u), in [0, {n + p}); got {i!r}."
            )
    if len(set(idx)) != len(idx) or not idx:
        raise ValueError(f"variables must be distinct and non-empty; got {idx}.")
    return n, p, all_names, idx


def _monomials(n_vars, degree, include_bias, interaction_only, include_interaction):
    """Exponent tuples in PySINDy's order (degree, then lexicographic)."""
    combos = [()] if include_bias else []
    for d in range(1, degree + 1):
        if not include_interaction:
            combos += [(v,) * d for v in range(n_vars)]
        elif interaction_only:
            combos += list(itertools.combinations(range(n_vars), d))
        else:
            combos += list(itertools.combinations_with_replacement(range(n_vars), d))
    return combos


def polynomial_library(
    degree: int,
    n_states: int,
    n_inputs: int = 0,
    *,
    include_bias: bool = True,
    interaction_only: bool = False,
    include_interaction: bool = True,
    variables: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
) -> Library:
    """All monomials up to ``degree`` in the chosen variables (PySINDy's ordering).

    Args:
        degree: the highest total degree (an integer >= 1).
        n_states: ``n``, the length of ``x``.
        n_inputs: ``p``, the length of ``u``.
        include_bias: include the constant candidate ``1``.
        interaction_only: only products of distinct variables (``x1 x2``, not ``x1^2``), as
            PySINDy's ``interaction_only``.
        include_interaction: ``False`` keeps only powers of single variables (no ``x1 x2``),
            as PySINDy's ``include_interaction=False``.
        variables: 0-based indices into ``concat(x, u)`` to build monomials of (default: all).
        names: names of all ``n + p`` variables (default ``x1..xn, u1..up``).

    Returns:
        The library; candidates ordered by degree, then lexicographically
        (``1, x1, x2, x1^2, x1 x2, x2^2, ...``).

    Raises:
        ValueError: for a non-integer or non-positive degree or dimension, bad ``variables``
            or ``names``, or ``interaction_only`` together with ``include_interaction=False``.
    """
    degree = _count(degree, "degree", 1)
    n, p, all_names, idx = _dims(n_states, n_inputs, names, variables)
    if interaction_only and not include_interaction:
        raise ValueError(
            "interaction_only=True keeps only cross terms and include_interaction=False removes "
            "them: choose one."
        )
    combos = _monomials(len(idx), degree, include_bias, interaction_only, include_interaction)

    def name_fn(variables):
        var_names = [variables[i] for i in idx]

        def term_name(c):
            if not c:
                return "1"
            parts = []
            for v in sorted(set(c)):
                k = c.count(v)
                parts.append(var_names[v] if k == 1 else f"{var_names[v]}^{k}")
            return " ".join(parts)

        return tuple(term_name(c) for c in combos)

    # Each monomial as a product of `degree` factors of [1, z]: index 0 is the constant 1, so
    # x1^2 is z[1] z[1] 1. Exact, and differentiable everywhere (z ** 0 is not at z = 0).
    factors = np.zeros((len(combos), degree), dtype=np.int32)
    for row, c in enumerate(combos):
        factors[row, : len(c)] = np.asarray(c, dtype=np.int32) + 1

    def fn(x, u):
        z = _variables(x, u, idx)
        z1 = jnp.concatenate([jnp.ones((1,), z.dtype), z])
        return jnp.prod(z1[factors], axis=1)

    return Library(fn, name_fn(all_names), n, p, all_names, name_fn)


def fourier_library(
    n_frequencies: int,
    n_states: int,
    n_inputs: int = 0,
    *,
    include_sin: bool = True,
    include_cos: bool = True,
    variables: Sequence[int] | None = None,
    names: Sequence[str] | None = None,
) -> Library:
    """``sin(k z_i)`` and ``cos(k z_i)`` for ``k = 1..n_frequencies`` and each chosen variable.

    Ordered by variable, then frequency, then sin before cos (PySINDy orders by frequency
    first; the candidates and names are otherwise the same, ``sin(2 x1)`` for PySINDy's
    ``sin(2 x0)``).

    Raises:
        ValueError: for a non-integer or non-positive ``n_frequencies``, bad dimensions, or
            neither sin nor cos.
    """
    n_frequencies = _count(n_frequencies, "n_frequencies", 1)
    n, p, all_names, idx = _dims(n_states, n_inputs, names, variables)
    if not (include_sin or include_cos):
        raise ValueError("fourier_library needs include_sin or include_cos (or both).")
    kinds = (("sin",) if include_sin else ()) + (("cos",) if include_cos else ())

    def name_fn(variables):
        out = []
        for i in idx:
            for k in range(1, n_frequencies + 1):
                arg = variables[i] if k == 1 else f"{k} {variables[i]}"
                out += [f"{kind}({arg})" for kind in kinds]
        return tuple(out)

    ks = jnp.arange(1, n_frequencies + 1, dtype=float)

    def fn(x, u):
        z = _variables(x, u, idx)
        kz = z[:, None] * ks[None, :]
        parts = [jnp.sin(kz)] * include_sin + [jnp.cos(kz)] * include_cos
        return jnp.stack(parts, axis=-1).reshape(-1)

    return Library(fn, name_fn(all_names), n, p, all_names, name_fn)


def identity_library(
    n_states: int, n_inputs: int = 0, *, names: Sequence[str] | None = None
) -> Library:
    """The variables themselves, ``x1..xn, u1..up``."""
    n, p, all_names, _ = _dims(n_states, n_inputs, names, None)
    return Library(
        lambda x, u: jnp.concatenate([x, u]), all_names, n, p, all_names, lambda v: tuple(v)
    )


def custom_library(
    functions: Sequence[Callable],
    names: Sequence[str],
    *,
    n_states: int | None = None,
    n_inputs: int | None = None,
) -> Library:
    """A library from scalar functions ``f(x, u) -> ()``, one per candidate.

    Args:
        functions: the candidates, each ``f(x (n,), u (p,)) -> ()``.
        names: one name per candidate (kept as given; :meth:`Library.rename` leaves them).
        n_states, n_inputs: the dimensions the functions are written for, checked against
            the data on every call. Pass them: without them nothing can check the data's
            width, and JAX clamps an out-of-range index (``x[5]`` of 3-state data reads
            ``x[2]``), a silent wrong answer. Combined with a library that declares its
            dimensions (``poly + custom``), the sum or product takes them over.

    Raises:
        ValueError: for unequal numbers of functions and names, no function, or bad
            dimensions.

    Example:
        >>> lib = custom_library([lambda x, u: x[0] * u[0]], ["x1 u1"])
    """
    functions = tuple(functions)
    names = tuple(str(n) for n in names)
    if len(functions) != len(names):
        raise ValueError(f"got {len(functions)} functions but {len(names)} names.")
    if not functions:
        raise ValueError("a library needs at least one candidate function.")
    n = None if n_states is None else _count(n_states, "n_states", 0)
    p = None if n_inputs is None else _count(n_inputs, "n_inputs", 0)

    def fn(x, u):
        return jnp.stack([jnp.asarray(f(x, u), x.dtype) for f in functions])

    return Library(fn, names, n, p)
