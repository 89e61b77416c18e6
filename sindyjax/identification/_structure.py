"""Structure templates: which candidate may appear in which equation (GenesisXi and friends)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .._typing import Array, Float

__all__ = ["genesis_xi", "structure_mask"]


def genesis_xi(theta_l: Sequence[int], n: int) -> Float[Array, "q n"]:
    """Algorithm A2 (GenesisXi): the template Xi0 from the paper's Theta_L.

    ``Xi0`` is a ``(q, n)`` matrix of zeros with a one at ``(k, Theta_L(k))`` for every
    candidate ``k``; ``Theta_L`` holds **1-based** equation numbers, exactly as in the paper's
    MATLAB listing A2 (where ``Theta_l`` is a typo for ``Theta_L``). For the paper's
    ``Theta_L = [9 1 2 3 6 5 4 7 8 9 10 10 11 11 12 12]`` and ``n = 12`` this is eq (26).

    Args:
        theta_l: length-``q`` sequence of 1-based equation numbers.
        n: number of equations (state dimension).

    Returns:
        A float NumPy array ``(q, n)`` of zeros and ones (usable as a mask).

    Raises:
        ValueError: if ``n < 1``, ``theta_l`` is empty or not integer, or an entry lies outside
            ``1..n``.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer; got {n!r}.")
    arr = np.asarray(theta_l)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"theta_l must be a non-empty 1-D sequence; got shape {arr.shape}.")
    if not np.all(np.equal(np.mod(arr, 1), 0)):
        raise ValueError(f"theta_l must hold integer equation numbers; got {arr.tolist()}.")
    arr = arr.astype(int)
    bad = np.flatnonzero((arr < 1) | (arr > n))
    if bad.size:
        k = int(bad[0])
        raise ValueError(
            f"theta_l[{k}] = {arr[k]} is outside 1..{n}: Theta_L holds 1-based equation numbers "
            f"(the paper's convention); subtract nothing, and check n = {n}."
        )
    xi0 = np.zeros((arr.size, int(n)))
    xi0[np.arange(arr.size), arr - 1] = 1.0
    return xi0


def structure_mask(
    candidates: Sequence[str] | int,
    n: int,
    allowed: Mapping[str | int, Sequence[int] | int],
) -> np.ndarray:
    """A general template: several equations per candidate allowed.

    Args:
        candidates: the library's candidate names (``Library.names``) or their number ``q``.
        n: number of equations.
        allowed: maps a candidate (its name, or its 1-based index) to the 1-based equation
            number(s) it may enter. Candidates not listed enter no equation.

    Returns:
        A boolean ``(q, n)`` mask.

    Raises:
        ValueError: for an unknown candidate name, an index outside ``1..q`` or an equation
            outside ``1..n``.

    Example:
        >>> structure_mask(["1", "x", "y"], 2, {"x": [1, 2], 3: 2})
    """
    names = list(candidates) if not isinstance(candidates, int) else None
    q = len(names) if names is not None else int(candidates)
    mask = np.zeros((q, int(n)), dtype=bool)
    for key, eqs in allowed.items():
        if isinstance(key, str):
            if names is None or key not in names:
                raise ValueError(f"unknown candidate {key!r}; known candidates: {names}.")
            row = names.index(key)
        else:
            if not 1 <= int(key) <= q:
                raise ValueError(f"candidate index {key} is outside 1..{q} (1-based).")
            row = int(key) - 1
        for e in np.atleast_1d(eqs):
            if not 1 <= int(e) <= n:
                raise ValueError(f"equation {e} for candidate {key!r} is outside 1..{n}.")
            mask[row, int(e) - 1] = True
    return mask
