"""GenesisXi (Algorithm A2) and structure masks."""

import numpy as np
import pytest
from _ports import genesis_xi_np

import sindyjax as sj
from sindyjax import quadcopter as qc

# Eq (26) of the paper, row by row (candidate k -> equation).
EQ26_ONES = [
    (1, 9),
    (2, 1),
    (3, 2),
    (4, 3),
    (5, 6),
    (6, 5),
    (7, 4),
    (8, 7),
    (9, 8),
    (10, 9),
    (11, 10),
    (12, 10),
    (13, 11),
    (14, 11),
    (15, 12),
    (16, 12),
]


def test_genesis_xi_gives_eq26():
    xi0 = sj.genesis_xi(qc.PAPER_THETA_L, 12)
    expected = np.zeros((16, 12))
    for k, e in EQ26_ONES:
        expected[k - 1, e - 1] = 1
    np.testing.assert_array_equal(xi0, expected)
    np.testing.assert_array_equal(xi0, genesis_xi_np(list(qc.PAPER_THETA_L), 12))
    np.testing.assert_array_equal(qc.paper_mask(), expected.astype(bool))
    assert np.array_equal(qc.paper_mask(), np.asarray(qc.true_xi()) != 0)


@pytest.mark.parametrize("bad", [[0, 1, 2], [1, 13], [1.5, 2]])
def test_genesis_xi_rejects_out_of_range(bad):
    with pytest.raises(ValueError, match="theta_l"):
        sj.genesis_xi(bad, 12)


def test_structure_mask_several_equations_per_candidate():
    names = ["1", "x", "y", "x y"]
    mask = sj.structure_mask(names, 3, {"x": [1, 2], 4: 3, "1": 1})
    expected = np.zeros((4, 3), bool)
    expected[1, [0, 1]] = True
    expected[3, 2] = True
    expected[0, 0] = True
    np.testing.assert_array_equal(mask, expected)
    with pytest.raises(ValueError, match="unknown candidate"):
        sj.structure_mask(names, 3, {"z": 1})
    with pytest.raises(ValueError, match="outside 1..3"):
        sj.structure_mask(names, 3, {"x": 4})
