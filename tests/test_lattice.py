"""The DLSM lattice: regular simple-cubic builder, clipping by a scene, quality figures."""

from __future__ import annotations

import numpy as np
import pytest

from dlsm.errors import InputError
from dlsm.lattice import ALPHA3D_SC18_TIMES_H, cubic_box_lattice


def _analytic_box_alpha(n: tuple[int, int, int], h: float) -> float:
    """Eq. 13 on the finite n_x x n_y x n_z box, counted by hand: face bonds along x number
    (n_x-1) n_y n_z (length h); edge-diagonal bonds in the xy planes 2 (n_x-1)(n_y-1) n_z
    (length sqrt(2) h); likewise for the other axes."""
    nx, ny, nz = n
    face = (nx - 1) * ny * nz + nx * (ny - 1) * nz + nx * ny * (nz - 1)
    edge = 2 * ((nx - 1) * (ny - 1) * nz + (nx - 1) * ny * (nz - 1) + nx * (ny - 1) * (nz - 1))
    return (face * h**2 + edge * 2 * h**2) / (nx * ny * nz * h**3)


@pytest.mark.parametrize("n", [(1, 1, 1), (2, 3, 4), (7, 5, 6)])
def test_box_alpha3d_analytic(n):
    h = 0.001
    lat = cubic_box_lattice(n, h)
    # pure counting and l^2 = h^2, 2h^2 exactly: only round-off (1e-12 relative) may differ
    assert lat.alpha3d == pytest.approx(_analytic_box_alpha(n, h), rel=1e-12)


def test_box_alpha3d_tends_to_unbounded_value():
    # the boundary deficit of alpha_3D is a surface effect, O(1/n): within 15 % at n = 20, and
    # the bounded value approaches 15/h monotonically from below
    h = 0.5
    prev = 0.0
    for n in (5, 10, 20, 40):
        a = cubic_box_lattice((n, n, n), h).alpha3d * h
        assert prev < a < ALPHA3D_SC18_TIMES_H
        prev = a
    assert prev == pytest.approx(ALPHA3D_SC18_TIMES_H, rel=3 * 1.5 / 40)  # deficit ~ 3*1.5/n


def test_box_bonds_csr_sets():
    n, h = (5, 6, 7), 0.01
    lat = cubic_box_lattice(n, h)
    assert np.all(lat.bond_i < lat.bond_j)
    coord = np.diff(lat.nbr_ptr)
    interior = np.all((lat.x0 > h) & (lat.x0 < np.array(n) * h - h), axis=1)
    assert np.all(coord[interior] == 18)  # 6 face + 12 edge neighbours
    assert coord.min() == 6  # a corner particle: 3 face + 3 edge neighbours
    # CSR is consistent with the bond list
    for p in (0, 17, lat.n_particles - 1):
        nb = lat.nbr_idx[lat.nbr_ptr[p]:lat.nbr_ptr[p + 1]]
        bd = lat.nbr_bond[lat.nbr_ptr[p]:lat.nbr_ptr[p + 1]]
        assert np.all((lat.bond_i[bd] == p) & (lat.bond_j[bd] == nb) | (lat.bond_j[bd] == p) & (lat.bond_i[bd] == nb))
    # bond vectors agree with positions
    d = lat.x0[lat.bond_j] - lat.x0[lat.bond_i]
    np.testing.assert_allclose(d, lat.n0 * lat.l0[:, None], atol=1e-12)
    # faces: outermost layer, area sums to the face area, outward normals
    L = np.array(n) * h
    for axis, c in enumerate("xyz"):
        for side in (0, 1):
            key = f"{c}{side}"
            ids = lat.sets[key]
            other = [a for a in range(3) if a != axis]
            assert lat.set_area[key].sum() == pytest.approx(L[other[0]] * L[other[1]], rel=1e-12)
            expect = h / 2 if side == 0 else L[axis] - h / 2
            np.testing.assert_allclose(lat.x0[ids, axis], expect, atol=1e-12)
            assert np.all(lat.set_normal[key][:, axis] == (1.0 if side else -1.0))
    assert lat.volume.sum() == pytest.approx(np.prod(L), rel=1e-12)
    assert np.all(lat.region == 1) and lat.sets["solid"].size == lat.n_particles


def test_box_deterministic():
    a, b = cubic_box_lattice((6, 5, 4), 0.1), cubic_box_lattice((6, 5, 4), 0.1)
    for f in ("x0", "bond_i", "bond_j", "l0", "n0", "nbr_ptr", "nbr_idx", "nbr_bond", "volume"):
        assert np.array_equal(getattr(a, f), getattr(b, f))


@pytest.mark.parametrize("boundary", ["paper", "cells"])
def test_a_part_of_a_box_is_the_box_cut_to_it(boundary):
    """A part built alone (a rank's ghosted box: its grid arrays span the part only, never the
    whole grid) has the whole box's particles, coordinates, bonds in the same order, face sets
    and areas, cut to the part. Its particles and bonds away from the part's cut faces have the
    whole box's volumes and bond weights; at those faces the node lattice lacks the cubes beyond
    (exact integer counting: equality)."""
    from dlsm.solvers.distributed import sub_lattice

    n, h = (9, 7, 8), 1e-3
    part = ((2, 7), (0, 7), (3, 9))  # cut at x = 2, 7 and z = 3; reaches past the box in z
    whole = cubic_box_lattice(n, h, boundary)
    lat = cubic_box_lattice(n, h, boundary, part=part)
    ijk = np.rint(whole.x0 / h - (0.5 if boundary == "paper" else 0.0)).astype(np.int64)
    lo = np.array([a for a, _ in part])
    hi = np.minimum([b for _, b in part], n)
    keep = np.nonzero(np.all((ijk >= lo) & (ijk < hi), axis=1))[0]
    cut, _ = sub_lattice(whole, keep)
    assert lat.n_particles == keep.size == 5 * 7 * 5
    for f in ("x0", "bond_i", "bond_j", "l0", "n0", "nbr_ptr", "nbr_idx", "nbr_bond"):
        assert np.array_equal(getattr(lat, f), getattr(cut, f)), f
    for name in whole.sets:
        assert np.array_equal(lat.sets[name], cut.sets[name]), name
        if name in whole.set_area:
            assert np.array_equal(lat.set_area[name], cut.set_area[name]), name
    pk = ijk[keep]
    inner = (pk[:, 0] > lo[0]) & (pk[:, 0] < hi[0] - 1) & (pk[:, 2] > lo[2])
    assert np.array_equal(lat.volume[inner], cut.volume[inner])
    both = inner[lat.bond_i] & inner[lat.bond_j]
    assert np.array_equal(lat.bond_weight[both], cut.bond_weight[both])
    if boundary == "paper":
        assert np.array_equal(lat.volume, cut.volume)
        assert np.array_equal(lat.bond_weight, cut.bond_weight)
    else:
        assert np.array_equal(lat.cells, cut.cells) and np.array_equal(lat.pcell, cut.pcell)


def test_box_bad_input():
    with pytest.raises(InputError):
        cubic_box_lattice((0, 2, 2), 0.1)
    with pytest.raises(InputError):
        cubic_box_lattice((2, 2, 2), -1.0)


def test_lattice_command_json_and_errors(capsys, tmp_path):
    import argparse
    import json

    import meshio

    from dlsm.lattice_commands import add_lattice_arguments, run_lattice

    p = argparse.ArgumentParser()
    add_lattice_arguments(p)
    out = tmp_path / "cube.vtu"
    assert run_lattice(p.parse_args(["triaxial_cube", "--size", "0.004", "--json", "--export", str(out)])) == 0
    d = json.loads(capsys.readouterr().out)
    # 5^3 box: corner particles have 6 neighbours, interior ones 18; volumes are exact
    assert d["n_particles"] == 125 and d["coordination_min"] == 6 and d["coordination_max"] == 18
    assert d["volume_ratio"] == pytest.approx(1.0, rel=1e-12)
    back = meshio.read(out)
    assert sum(len(c.data) for c in back.cells if c.type == "tetra") == d["n_tetra"]
    with pytest.raises(InputError):
        run_lattice(p.parse_args(["no_such_scene", "--size", "0.01"]))
    with pytest.raises(InputError):
        run_lattice(p.parse_args(["triaxial_cube", "--size", "-1"]))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_node_lattice_alpha3d_as_printed_is_the_bulk_value(n):
    # Eq. 13 over the finite model, with each bond weighted by its cubes' share and each
    # particle's volume its cubes' eighths: every cube contributes the bulk lattice's sum, so
    # the printed alpha_3D is 15/h at any size (the paper's lattice: smaller, 10.08/h at 5^3)
    from dlsm.state import bulk_alpha3d

    lat = cubic_box_lattice((n, n, n), 0.01, boundary="cells")
    assert lat.alpha3d == pytest.approx(15.0 / 0.01, rel=1e-12)
    assert bulk_alpha3d(lat) == pytest.approx(15.0 / 0.01, rel=1e-12)


def _sliver_block(top_fraction: float):
    """A node lattice of 3 x 2 x 2 whole cubes (h = 1 mm) with one more cube on top of the
    middle column of solid fraction ``top_fraction``: its 4 upper corners are held by it alone."""
    from dlsm.lattice import regular_lattice

    dims = (4, 3, 4)
    ijk = np.array([(i, j, k) for i in range(4) for j in range(3) for k in range(3)]
                   + [(i, j, 3) for i in (1, 2) for j in (0, 1)])
    frac = np.zeros(dims)
    frac[:3, :2, :2] = 1.0
    frac[1, 0, 2] = top_fraction
    return regular_lattice(ijk, dims, np.zeros(3), 1e-3, boundary="cells", fraction=frac)


@pytest.mark.parametrize("fraction", [0.01, 0.05])
def test_a_sliver_corner_counts_in_the_least_squares_as_much_as_its_solid(fraction):
    """The least-squares strain weighs each bond by the solid around it (Eqs. 18-19 with the
    bond's weight): moving an upper corner of the top cube moves the strain of the solid
    particle under it (on the block's top face) in proportion to the cube's solid fraction,
    against a whole cube's corner moved alike. Unweighted, the ratio is exactly 1 (the least
    squares sees only which bonds exist), and a sliver's free corners, held by almost nothing,
    set the strain of the surface under them: the notch root's surface stress did not converge
    (docs/measurements.md). Bound: the fraction times 2, room for the weights' other terms (the
    bonds to the corner are shared with no other cube, so their weight is the fraction itself,
    while the whole cubes' bonds at the same particle weigh 1/4 to 1)."""
    from dlsm import operations as ops
    from dlsm.material.models import ElasticMaterial
    from dlsm.state import EngineSettings, new_state

    def strain_change(top_fraction: float) -> float:
        lat = _sliver_block(top_fraction)
        st = new_state(lat, ElasticMaterial(1e9, 0.2), 2000.0, EngineSettings())
        corner = int(np.argmin(np.linalg.norm(lat.x0 - [1e-3, 0.0, 3e-3], axis=1)))
        under = int(np.argmin(np.linalg.norm(lat.x0 - [1e-3, 0.0, 2e-3], axis=1)))
        assert np.allclose(lat.x0[corner], [1e-3, 0.0, 3e-3]) and np.allclose(lat.x0[under], [1e-3, 0.0, 2e-3])
        u = np.zeros((lat.n_particles, 3))
        u[corner, 2] = 1e-6
        eps = ops.local_strain(st, u, np.zeros((lat.n_particles, 6)))
        return float(np.abs(eps[under]).max())

    whole = strain_change(1.0)
    assert whole > 0.0
    assert strain_change(fraction) <= 2.0 * fraction * whole
