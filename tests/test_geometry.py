"""Scenes from gmsh and their lattices: same model, groups on the right surfaces, volumes."""

from __future__ import annotations

import numpy as np
import pytest

from dlsm.geometry.scenes import SCENES, build_scene, dam_settlement, notch_plate, triaxial_cube
from dlsm.lattice import (build_lattice, cubic_box_lattice, fabric_tensor, fabric_tensor4,
                          interior_bond_weight, isotropic4, lattice_quality)


def _tet_volume(mesh) -> float:
    a, b, c, d = (mesh.points[mesh.tetra[:, k]] for k in range(4))
    return float(np.abs(np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a)).sum() / 6)


def _dist_to_triangles(x: np.ndarray, tri_pts: np.ndarray) -> np.ndarray:
    """Distance of points x (P,3) to the nearest of the triangles' vertices/centroids, an upper
    bound of the true point-triangle distance good enough for 'lies on this surface' checks
    when triangles are small (edge <= tet size)."""
    from scipy.spatial import cKDTree

    cloud = np.concatenate([tri_pts.reshape(-1, 3), tri_pts.mean(axis=1)])
    return cKDTree(cloud).query(x)[0]


@pytest.fixture(scope="module")
def notch():
    return notch_plate(mesh_size_m=0.006, notch_mesh_size_m=0.002)


@pytest.fixture(scope="module")
def notch_lat(notch):
    return build_lattice(notch, 0.002)


def test_cube_scene_lattice_equals_box_lattice():
    # the clipped lattice of the gmsh cube is the box lattice itself, bit for bit
    mesh = triaxial_cube(side_m=0.02)
    lat = build_lattice(mesh, 0.002)
    box = cubic_box_lattice((10, 10, 10), 0.002)
    for f in ("x0", "bond_i", "bond_j", "l0", "n0", "nbr_ptr", "nbr_idx", "volume"):
        assert np.array_equal(getattr(lat, f), getattr(box, f)), f
    for key in ("x0", "x1", "y0", "y1", "z0", "z1"):
        assert np.array_equal(lat.sets[key], box.sets[key])
        # sampled tributary areas sum to the face exactly (round-off only) ...
        assert lat.set_area[key].sum() == pytest.approx(0.02**2, rel=1e-12)
        # ... and the sampled normals are the face's
        np.testing.assert_allclose(lat.set_normal[key], box.set_normal[key], atol=1e-12)


def test_mesh_volume_and_groups(notch):
    # a tet mesh of a curved notch: chord error ~ s^2/(8R) per unit arc, s = 2 mm, R = 20 mm
    # -> relative volume deficit of the notch area < 1e-3 of the plate
    assert _tet_volume(notch) == pytest.approx(notch.meta["solid_volume_m3"], rel=1e-3)
    assert set(notch.groups) >= {"left", "right", "notch", "top", "bottom", "front", "back", "solid"}
    lo, hi = notch.points.min(0), notch.points.max(0)
    np.testing.assert_allclose(lo, 0.0, atol=1e-12)
    np.testing.assert_allclose(hi, [0.2, 0.1, 0.01], atol=1e-12)


def test_lattice_volume_matches_solid(notch, notch_lat):
    # voxel volume vs solid: the error is a boundary layer, |dV| <= (h/2) * curved area (only the
    # notch cuts cells; the plane faces lie on cell faces)
    h = notch_lat.spacing
    curved = np.pi * 0.02 * 0.01
    assert abs(notch_lat.volume.sum() - _tet_volume(notch)) <= 0.5 * h * curved


def test_every_group_on_its_surface(notch, notch_lat):
    h = notch_lat.spacing
    for name, (dim, tag) in notch.groups.items():
        ids = notch_lat.sets[name]
        assert ids.size > 0, name
        if dim == 2:
            tris = notch.points[notch.triangles[notch.facet_tags == tag]]
            # a boundary particle centre lies within half a cell diagonal of its surface (plus
            # the triangle size, as the distance bound uses vertices and centroids)
            d = _dist_to_triangles(notch_lat.x0[ids], tris)
            assert d.max() <= 0.5 * np.sqrt(3) * h + 0.006, name
            # tributary areas sum to the group's area (exact: the samples partition triangles)
            a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
            area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
            assert notch_lat.set_area[name].sum() == pytest.approx(area, rel=1e-10)
    # plane faces: outermost layer, outward normal
    assert np.allclose(notch_lat.x0[notch_lat.sets["left"], 0], h / 2)
    assert np.allclose(notch_lat.x0[notch_lat.sets["right"], 0], 0.2 - h / 2)
    assert np.allclose(notch_lat.set_normal["right"], [1, 0, 0])
    # the notch face: particles about R from the notch axis, normals pointing to the axis
    x = notch_lat.x0[notch_lat.sets["notch"]]
    r = np.hypot(x[:, 0] - 0.1, x[:, 1] - 0.1)
    assert np.all(np.abs(r - 0.02) <= np.sqrt(2) * h)
    nrm = notch_lat.set_normal["notch"]
    radial = np.column_stack([x[:, 0] - 0.1, x[:, 1] - 0.1]) / r[:, None]
    assert np.all(np.einsum("ij,ij->i", nrm[:, :2], radial) < -0.5)
    # the monitoring line: x = 0.1, z = 0.005, y in [0, 0.08]
    m = notch_lat.x0[notch_lat.sets["monitor"]]
    assert np.all(np.abs(m[:, 0] - 0.1) <= h / 2 + 1e-12) and m[:, 1].max() < 0.08
    assert notch_lat.x0[notch_lat.sets["pin_origin"][0]] == pytest.approx([h / 2] * 3)


def test_fabric_isotropic_away_from_boundaries(notch_lat):
    w = interior_bond_weight(notch_lat)
    assert w.sum() > 0
    # an interior particle's 18-bond star is exactly isotropic (2nd order and l^2-weighted 4th
    # order, docs/model.md), so only round-off remains: 1e-10 relative
    np.testing.assert_allclose(fabric_tensor(notch_lat, w), np.eye(3) / 3, atol=1e-10)
    np.testing.assert_allclose(fabric_tensor4(notch_lat, w), isotropic4(), atol=1e-10)
    q = lattice_quality(notch_lat)
    assert q.coordination_max == 18 and q.coordination_min >= 4


def test_same_input_same_lattice(notch, notch_lat):
    again = build_lattice(notch_plate(mesh_size_m=0.006, notch_mesh_size_m=0.002), 0.002)
    assert np.array_equal(again.x0, notch_lat.x0) and np.array_equal(again.bond_j, notch_lat.bond_j)
    for k in notch_lat.sets:
        assert np.array_equal(again.sets[k], notch_lat.sets[k])
    for k in notch_lat.set_area:
        assert np.array_equal(again.set_area[k], notch_lat.set_area[k])


def test_dam_layers_and_lines():
    mesh = dam_settlement(particle_size_m=1.5, mesh_size_m=6.0)
    lat = build_lattice(mesh, 1.5)
    assert mesh.plane_axis == 2 and lat.plane_axis == 2
    y = lat.x0[:, 1]
    for k in range(1, 11):
        ids = lat.sets[f"layer_{k}"]
        assert ids.size > 0
        # a layer's particles lie in its 4.5 m band (cell centres, so strictly inside)
        assert y[ids].min() >= 4.5 * (k - 1) and y[ids].max() <= 4.5 * k
    assert np.allclose(lat.x0[lat.sets["foundation"], 1], 0.75)
    for name in ("vertical_1", "vertical_2", "horizontal_1"):
        assert lat.sets[name].size > 0
    # slice volume: slopes 1:1.5 on a 1.5 m grid cut cells; the voxel error is bounded by
    # (h/2) * the sloping faces' area
    slope_area = 2 * 45 * np.hypot(1, 1.5) * mesh.meta["thickness_m"]
    assert abs(lat.volume.sum() - mesh.meta["solid_volume_m3"]) <= 0.75 * slope_area


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_scene_builds_with_named_groups(name):
    size = {"dam_settlement": 3.0, "dam_seismic": 3.0}.get(name)
    mesh = build_scene(name, mesh_size_m=size or None, particle_size_m=size)
    assert mesh.tetra.shape[0] > 0 and mesh.triangles.shape[0] > 0
    for gname, (dim, tag) in mesh.groups.items():
        tags = mesh.cell_tags if dim == 3 else mesh.facet_tags
        assert np.any(tags == tag), gname
    # the FEM mesh (tets + facet tags) and the lattice share the gmsh model: same bounding box
    h = size or (0.002 if name != "triaxial_cube" else 0.002)
    lat = build_lattice(mesh, h)
    lo, hi = mesh.points.min(0), mesh.points.max(0)
    assert np.all(lat.x0.min(0) >= lo) and np.all(lat.x0.max(0) <= hi)
    # the first cell centre inside lies within one cell of the bounding box, except at the dam's
    # acute toes (slope 1:1.5): a centre at height h/2 needs x >= 1.5 h/2 from the toe, so 2 h
    gap = 2 * h if name.startswith("dam") else h
    assert np.all(lat.x0.min(0) - lo <= gap) and np.all(hi - lat.x0.max(0) <= gap)
    assert set(mesh.groups) <= set(lat.sets)


def test_cut_node_lattice_of_a_scene():
    # the node lattice of the gmsh cube is the node box lattice (no cube is cut); that of the
    # notch plate keeps every grid cube the plate covers with its solid fraction: its volume is
    # the solid's to the sampling (8^3 centres per cube: a cut cube's fraction is off by at most
    # a few 1/512; 1e-3 of the plate), no kept cube below the smallest fraction, and the quality
    # report counts the cut ones
    from dlsm.lattice import CUT_FRACTION_MIN, lattice_quality

    cube = build_lattice(triaxial_cube(side_m=0.02), 0.002, boundary="cells")
    box = cubic_box_lattice((11, 11, 11), 0.002, boundary="cells")
    for f in ("x0", "bond_i", "bond_j", "bond_weight", "volume", "cells"):
        assert np.array_equal(getattr(cube, f), getattr(box, f)), f
    assert np.all(cube.cell_fraction == 1.0)
    mesh = notch_plate(mesh_size_m=0.006, notch_mesh_size_m=0.002)
    lat = build_lattice(mesh, 0.005, boundary="cells")
    q = lattice_quality(lat, mesh.meta.get("solid_volume_m3"))
    assert q.boundary == "cells" and q.cut_cubes > 0
    assert CUT_FRACTION_MIN <= q.cut_fraction_min < 1.0
    assert abs(q.volume_ratio - 1.0) < 1e-3
    assert np.all((lat.pcell >= 0).sum(axis=1) >= 1)  # every particle is a corner of a kept cube
    assert any("cut by the surface" in line for line in q.lines())


def test_cut_fraction_follows_the_surface_not_the_samples():
    # a cube of side 8.6 h: its last layer of grid cubes holds 0.6 of a cube along each axis.
    # Counting the 8^3 sample centres inside gives 5/8 = 0.625 for a face cube; the sub-cubes'
    # shares under the surface's plane give 0.6 exactly there; along the edges and at the
    # corner a sub-cube that two faces cut is given the nearest plane's share, 0.8 of 0.64 for
    # m of its m^3 sub-cubes, so 0.16 m / m^3 = 2.5e-3 per plane pair (m = 8) at most
    side = 0.02
    h = side / 8.6
    lat = build_lattice(triaxial_cube(side_m=side), h, boundary="cells")
    ijk = np.rint((lat.x0[lat.cells[:, 0]] - lat.x0.min(0)) / h).astype(int)  # cube origins
    last = ijk == 8
    exact = np.prod(np.where(last, 0.6, 1.0), axis=1)
    face = last.sum(axis=1) == 1
    assert np.allclose(lat.cell_fraction[face], 0.6, rtol=0, atol=1e-12)
    assert np.all(np.abs(lat.cell_fraction - exact) <= 3 * 2.5e-3)
    assert np.all(lat.cell_fraction[last.sum(axis=1) == 0] == 1.0)


def test_crack_picture_from_a_script_without_a_main_guard(tmp_path):
    # the renderer runs in its own interpreter without re-importing the caller's script: a
    # script with no __main__ guard runs once (a multiprocessing "spawn" child re-ran it and
    # hung) and the picture's pixels are not all one colour (something was drawn)
    import subprocess
    import sys

    script = tmp_path / "user.py"
    png = tmp_path / "cracks.png"
    script.write_text(
        "import numpy as np\n"
        "from dlsm.lattice import cubic_box_lattice\n"
        "from dlsm.geometry.plot import plot_cracks\n"
        "lat = cubic_box_lattice((4, 4, 4), 0.01)\n"
        "b = np.zeros(lat.n_bonds, bool); b[:5] = True\n"
        f"print('written', plot_cracks(lat, b, np.zeros((lat.n_particles, 3)), {str(png)!r}, 'check'))\n")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["written True"]
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.reshape(-1, img.shape[-1]).std(axis=0).max() > 0.01


def _owned_boxes(dims, plane_axis):
    """Four owned boxes that split the grid at its middle along two axes other than the plane
    slice's (as a DMDA of 4 ranks would), each with its ghosted box (2 layers, clipped)."""
    from dlsm.lattice import GridPart

    axes = [a for a in range(3) if a != plane_axis][:2]
    cuts = {a: (0, dims[a] // 2, dims[a]) for a in axes}
    parts = []
    for lo0, hi0 in zip(cuts[axes[0]][:-1], cuts[axes[0]][1:]):
        for lo1, hi1 in zip(cuts[axes[1]][:-1], cuts[axes[1]][1:]):
            own = [(0, d) for d in dims]
            own[axes[0]], own[axes[1]] = (lo0, hi0), (lo1, hi1)
            ghost = [(max(0, a - 2), min(d, b + 2)) if k in axes else (a, b)
                     for k, ((a, b), d) in enumerate(zip(own, dims))]
            parts.append(GridPart(tuple(own), tuple(ghost)))
    return parts


@pytest.mark.parametrize("scene,boundary", [("notch", "cells"), ("notch", "paper"),
                                            ("dam", "cells"), ("dam", "paper")])
def test_a_part_of_a_scene_lattice_is_the_whole_cut_to_it(scene, boundary):
    """A rank's part of a clipped lattice, built alone (only the cubes and cells that touch its
    ghosted box are sampled), has the whole lattice's particles in its box; its own particles
    have the whole's coordinates, volumes, regions, neighbour lists in the same order, bond
    weights and geometry, cubes, and face, line and region sets with their areas and normals,
    bit for bit (the same sums in the same order: equality, no tolerance), and the same bond
    numbers (the breakage events' tie order: increasing in the whole's bond order, wrapped
    bonds of the plane slice too). Four parts cover the whole, each owned particle once."""
    from dlsm.lattice import lattice_grid
    from dlsm.solvers.distributed import bond_numbers

    if scene == "notch":
        mesh, h = notch_plate(mesh_size_m=0.008, notch_mesh_size_m=0.004), 0.004
    else:
        h = 4.0
        mesh = dam_settlement(particle_size_m=h)
    whole = build_lattice(mesh, h, boundary=boundary)
    origin, dims = lattice_grid(mesh, h, boundary)
    w_ijk = np.rint((whole.x0 - origin) / h).astype(np.int64)
    w_lin = np.ravel_multi_index(w_ijk.T, dims)
    assert np.all(np.diff(w_lin) > 0)  # C order
    w_keys = bond_numbers(whole, w_lin)
    assert np.all(np.diff(w_keys) > 0)
    seen = np.zeros(whole.n_particles, dtype=int)
    for part in _owned_boxes(dims, mesh.plane_axis):
        lat = build_lattice(mesh, h, boundary=boundary, part=part)
        ijk = np.rint((lat.x0 - origin) / h).astype(np.int64)
        g = np.searchsorted(w_lin, np.ravel_multi_index(ijk.T, dims))
        assert np.array_equal(w_lin[g], np.ravel_multi_index(ijk.T, dims))
        inbox = np.all([(w_ijk[:, a] >= lo) & (w_ijk[:, a] < hi)
                        for a, (lo, hi) in enumerate(part.ghosted)], axis=0)
        assert np.array_equal(g, np.nonzero(inbox)[0])  # every particle of the box, in order
        own = np.all([(ijk[:, a] >= lo) & (ijk[:, a] < hi) for a, (lo, hi) in enumerate(part.owned)],
                     axis=0)
        p = np.nonzero(own)[0]
        seen[g[p]] += 1
        for f in ("x0", "volume", "region"):
            assert np.array_equal(getattr(lat, f)[p], getattr(whole, f)[g[p]]), f
        wt, wc = whole.geometry()
        lt, lc = lat.geometry()
        keys = bond_numbers(lat, w_lin[g])
        for q, P in zip(p, g[p]):
            a, b = lat.nbr_ptr[q], lat.nbr_ptr[q + 1]
            A, B = whole.nbr_ptr[P], whole.nbr_ptr[P + 1]
            assert np.array_equal(g[lat.nbr_idx[a:b]], whole.nbr_idx[A:B])
            lb, wb = lat.nbr_bond[a:b], whole.nbr_bond[A:B]
            assert np.array_equal(lat.bond_weight[lb], whole.bond_weight[wb])
            assert np.array_equal(lt[lc[lb]], wt[wc[wb]])
            assert np.array_equal(keys[lb], w_keys[wb])
        if boundary == "cells":
            for q, P in zip(p, g[p]):
                has = lat.pcell[q] >= 0
                assert np.array_equal(has, whole.pcell[P] >= 0)
                c, C = lat.pcell[q][has], whole.pcell[P][has]
                assert np.array_equal(g[lat.cells[c]], whole.cells[C])
                assert np.array_equal(lat.cell_fraction[c], whole.cell_fraction[C])
        for name, ids in whole.sets.items():
            if name in mesh.meta.get("points", {}):
                continue  # the nearest over the ranks: dlsm.solvers.distributed
            mine = own[lat.sets[name]]
            assert np.array_equal(g[lat.sets[name][mine]], np.intersect1d(ids, g[p])), name
            if name in whole.set_area:
                at = np.searchsorted(ids, g[lat.sets[name][mine]])
                assert np.array_equal(lat.set_area[name][mine], whole.set_area[name][at]), name
                assert np.array_equal(lat.set_normal[name][mine], whole.set_normal[name][at]), name
    assert np.all(seen == 1)
