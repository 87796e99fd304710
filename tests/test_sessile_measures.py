"""The drop measures of the wetting scenes (:func:`validation.sessile.drop_shape`) on lattice caps of
known size: a pair of particles riding above the surface (as the 3D fringe particles do) does not set
the drop's height, nor fringe particles ahead of its contact line its footprint; a lone particle is
counted as a stray, and a cluster of four sets the height."""
from __future__ import annotations

import numpy as np
import pytest

from validation.sessile import drop_shape

SP = 1.0e-4          # particle spacing [m]


def _hemisphere(R_cells: float = 8.0):
    """Particles at the cell centres of a hemisphere of radius R_cells · SP on the plane z = 0."""
    n = int(np.ceil(R_cells))
    g = (np.arange(-n, n) + 0.5) * SP
    x = np.stack(np.meshgrid(g, g, g[g > 0], indexing="ij"), axis=-1).reshape(-1, 3)
    x = x[np.linalg.norm(x, axis=1) < R_cells * SP]
    return x, np.full(len(x), SP ** 3)


def _shape(x, vol):
    return drop_shape(x, vol, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), SP)


def test_a_pair_riding_above_the_drop_does_not_set_its_height():
    x, vol = _hemisphere()
    ref = _shape(x, vol)
    assert abs(ref["height"] - 8.0 * SP) < SP              # the cap's apex, to a particle spacing
    top = x[np.argmax(x[:, 2])]
    pair = top + np.array([[0.0, 0.0, 2.5 * SP], [SP, 0.0, 2.5 * SP]])   # beyond 2 SP of the cap
    lone = np.array([[0.0, 0.0, 20.0 * SP]])
    d = _shape(np.vstack([x, pair, lone]), np.full(len(x) + 3, SP ** 3))
    assert d["stray"] == 1                                  # the lone one; the pair is not lone
    assert d["height"] == ref["height"]
    assert d["base"] == pytest.approx(ref["base"], rel=1e-3)   # (the pair moves the centroid a little)


def test_a_cluster_of_four_above_the_drop_sets_its_height():
    x, vol = _hemisphere()
    ref = _shape(x, vol)
    top = x[np.argmax(x[:, 2])]
    quad = top + np.array([[0, 0, 2.5], [1, 0, 2.5], [0, 1, 2.5], [1, 1, 2.5]]) * SP
    d = _shape(np.vstack([x, quad]), np.full(len(x) + 4, SP ** 3))
    assert d["height"] == pytest.approx(ref["height"] + 2.5 * SP, rel=1e-9)


def test_fringe_particles_ahead_of_the_contact_line_do_not_set_the_footprint():
    x, vol = _hemisphere()
    slope = (1.0, 0.0, 0.0)
    ref = drop_shape(x, vol, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), SP, slope)
    assert abs(ref["length"] - 16.0 * SP) < 1.5 * SP and abs(ref["width"] - ref["length"]) < 1e-12
    low = x[:, 2].min()
    fringe = np.array([[12.0 * SP, 0.0, low], [13.0 * SP, 0.0, low], [-13.0 * SP, 0.0, low]])
    d = drop_shape(np.vstack([x, fringe]), np.full(len(x) + 3, SP ** 3), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), SP, slope)
    assert d["stray"] == 1                                  # the one behind; the pair ahead is not lone
    assert d["length"] == ref["length"] and d["width"] == ref["width"]
