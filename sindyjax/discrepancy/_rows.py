"""Regression rows of the discrepancy engine: nominal columns, candidate blocks, targets.

The selection engine (:mod:`._select`) reads rows through one interface (``b``, ``rows``,
``n_eq``, ``folds``, ``scale``, ``mask``, ``design(eq, spec)``). :class:`GivenRows` holds rows
built elsewhere (a user's, or those :func:`sindyjax.discrepancy.discover` builds from a
library); a system may bring its own (the quadcopter's flight rows compute effect columns at
a setting on demand).
"""

from __future__ import annotations

import numpy as np

from ._nuisance import cosine_basis, orthonormal
from ._stats import cv_folds

__all__ = ["GivenRows"]


class GivenRows:
    """Given rows ``b ~= A Xi`` with a nominal mask and candidate blocks.

    Args:
        theta: nominal columns ``(r, q)``.
        target: targets ``(r, n)``.
        mask: ``(q, n)`` nominal structure.
        blocks: ``{name: (columns (r, k), [1-based equations of each column])}``.
        block_size: rows per cross-validation block.
        t_rows: the rows' times ``(r,)`` (needed by :meth:`remove_slow` only).
        segments: the row count of each segment (flight) in order; default one segment.
    """

    def __init__(self, theta, target, mask, blocks, block_size, t_rows=None, segments=None):
        self.paper = np.asarray(theta, float)
        self.b = np.asarray(target, float)
        self.mask = np.asarray(mask, bool)
        self.blocks = blocks
        self.rows, self.n_eq = self.b.shape
        self.folds = cv_folds(self.rows, block=block_size)
        self.scale = np.sqrt(np.mean(self.b**2, axis=0))
        self.effects = ()
        self.t_rows = None if t_rows is None else np.asarray(t_rows, float)
        self.segments = (self.rows,) if segments is None else tuple(int(k) for k in segments)
        if self.t_rows is not None and self.t_rows.shape != (self.rows,):
            raise ValueError(
                f"t_rows must be ({self.rows},) like the rows; got {self.t_rows.shape}."
            )
        if sum(self.segments) != self.rows:
            raise ValueError(f"segments {self.segments} must add up to the {self.rows} rows.")
        self.slow = None  # the orthonormal nuisance partialled out (remove_slow)

    def remove_slow(self, cutoff_hz: float) -> int:
        """Partial a slowly varying disturbance of unknown shape out of every row (targets,
        nominal columns and candidate blocks): each segment's zero-mean cosines up to
        ``cutoff_hz`` (:func:`sindyjax.discrepancy.cosine_basis`); returns its dimension."""
        if self.t_rows is None or np.shape(self.t_rows) != (self.rows,):
            raise ValueError(
                f"remove_slow needs the times of the {self.rows} rows: build GivenRows with "
                "t_rows=."
            )
        if sum(self.segments) != self.rows:
            raise ValueError(f"segments {self.segments} must add up to the {self.rows} rows.")
        ends = np.cumsum([0, *self.segments])
        parts = []
        for lo, hi in zip(ends[:-1], ends[1:], strict=True):
            basis = orthonormal(cosine_basis(self.t_rows[lo:hi], cutoff_hz, hi - lo))
            block = np.zeros((self.rows, basis.shape[1]))
            block[lo:hi] = basis
            parts.append(block)
        self.slow = np.concatenate(parts, axis=1)
        if self.slow.shape[1] == 0:
            self.slow = None
            return 0
        project = lambda a: a - self.slow @ (self.slow.T @ a)  # noqa: E731
        self.paper, self.b = project(self.paper), project(self.b)
        self.blocks = {k: (project(a), eqs) for k, (a, eqs) in self.blocks.items()}
        return int(self.slow.shape[1])

    def design(self, eq, spec, override=None):
        """Columns of equation ``eq`` (0-based) for the candidates in ``spec``, with labels
        ``("paper", nominal column)`` or ``(candidate, column index)``."""
        cols = [self.paper[:, self.mask[:, eq]]]
        labels = [("paper", int(i)) for i in np.flatnonzero(self.mask[:, eq])]
        for name, (a, eqs) in self.blocks.items():
            if name in spec:
                idx = [i for i, q in enumerate(eqs) if eq + 1 in q]
                if idx:
                    cols.append(a[:, idx])
                    labels += [(name, i) for i in idx]
        return np.concatenate(cols, axis=1), labels
