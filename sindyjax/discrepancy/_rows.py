"""Regression rows of the discrepancy engine: nominal columns, candidate blocks, targets.

The selection engine (:mod:`._select`) reads rows through one interface (``b``, ``rows``,
``n_eq``, ``folds``, ``scale``, ``mask``, ``design(eq, spec)``). :class:`GivenRows` holds rows
built elsewhere (a user's, or those :func:`sindyjax.discrepancy.discover` builds from a
library); a system may bring its own (the quadcopter's flight rows compute effect columns at
a setting on demand).
"""

from __future__ import annotations

import numpy as np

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
    """

    def __init__(self, theta, target, mask, blocks, block_size):
        self.paper = np.asarray(theta, float)
        self.b = np.asarray(target, float)
        self.mask = np.asarray(mask, bool)
        self.blocks = blocks
        self.rows, self.n_eq = self.b.shape
        self.folds = cv_folds(self.rows, block=block_size)
        self.scale = np.sqrt(np.mean(self.b**2, axis=0))
        self.effects = ()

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
