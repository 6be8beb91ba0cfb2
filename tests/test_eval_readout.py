"""Readouts of Eq. 7 on hand-built latents."""

import numpy as np
import pytest

from evaluation.readout import graph_readout, node_readout

# window 0: robot (node 1) and humans 0, 2; window 1: robot (node 0) and human 1
MU = np.array([[1, 0], [10, 20], [3, 4], [7, 7], [5, -5]], np.float32)
WIN = np.array([0, 0, 0, 1, 1])
NODE = np.array([0, 1, 2, 0, 1])
TAU = np.array([1, 0, 1, 0, 1])


def test_graph_readout_by_hand():
    g = graph_readout(MU, WIN, TAU, 0, np.array([1, 0]))
    np.testing.assert_allclose(g, [[7, 7, 5, -5], [10, 20, 2, 2]])
    np.testing.assert_allclose(graph_readout(MU, WIN, TAU, 0, [0], mode="robot"), [[10, 20]])
    np.testing.assert_allclose(graph_readout(MU, WIN, TAU, 0, [0], mode="bystander"), [[2, 2]])


def test_node_readout_by_hand():
    r = node_readout(MU, WIN, NODE, TAU, 0, np.array([0, 1, 0]), np.array([2, 1, 0]))
    np.testing.assert_allclose(r, [[10, 20, 3, 4], [7, 7, 5, -5], [10, 20, 1, 0]])
    np.testing.assert_allclose(node_readout(MU, WIN, NODE, TAU, 0, [1], [1], mode="bystander"), [[5, -5]])


def test_row_order_does_not_matter():
    perm = np.random.default_rng(0).permutation(len(MU))
    a = node_readout(MU, WIN, NODE, TAU, 0, [0, 1], [0, 1])
    b = node_readout(MU[perm], WIN[perm], NODE[perm], TAU[perm], 0, [0, 1], [0, 1])
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(graph_readout(MU[perm], WIN[perm], TAU[perm], 0, [0, 1]),
                               graph_readout(MU, WIN, TAU, 0, [0, 1]), rtol=1e-6)


def test_missing_rows_raise():
    with pytest.raises(KeyError):
        node_readout(MU, WIN, NODE, TAU, 0, [0], [5])
    with pytest.raises(KeyError):
        graph_readout(MU, WIN, TAU, 0, [7])
