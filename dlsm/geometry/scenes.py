"""The paper's scenes as gmsh models (OpenCASCADE kernel), meshed into one :class:`SceneMesh`.

Every builder takes its dimensions in metres (paper values as defaults) and a tetrahedral mesh
size, and returns a SceneMesh whose physical groups name every face, region and line that the
scene loads, fixes, measures or stages. The FEM reference meshes from it directly; the DLSM
lattice is clipped by the same tetrahedra (``dlsm.lattice.build_lattice``). No dolfinx here.

Axes: x, y, z; for the dam slices y is vertical (up) and z the out-of-plane axis (plane_axis=2).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dlsm.errors import InputError
from dlsm.geometry.gmsh_model import extract_scene_mesh, gmsh_session, surfaces_by_box
from dlsm.geometry.mesh import SceneMesh

#: physical tag numbering: regions 1.., faces 101..
REGION_TAG0 = 1
FACE_TAG0 = 101


def _positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise InputError(f"scene option {name} must be a positive length in metres, got {value!r}")
    return float(value)


def _mesh_3d(gmsh, size_max: float, size_min: float | None = None) -> None:
    gmsh.option.setNumber("Mesh.MeshSizeMax", size_max)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size_min if size_min is not None else 0.0)
    gmsh.model.mesh.generate(3)


def _face_box(lo: np.ndarray, hi: np.ndarray, axis: int, side: int) -> tuple[np.ndarray, np.ndarray]:
    """The flat box (lo', hi') of the face of box [lo, hi] normal to ``axis`` at side 0 (lo) or 1 (hi)."""
    flo, fhi = lo.copy(), hi.copy()
    if side == 0:
        fhi[axis] = lo[axis]
    else:
        flo[axis] = hi[axis]
    return flo, fhi


def box_face_groups(gmsh, lo: np.ndarray, hi: np.ndarray, names: dict[str, tuple[int, int]],
                     tag0: int, tol: float) -> dict[str, int]:
    """Physical 2-D groups for box-aligned planar faces: name -> (axis, side 0/1)."""
    surfaces = [s for _, s in gmsh.model.getEntities(2)]
    tags = {}
    for k, (gname, (axis, side)) in enumerate(names.items()):
        found = surfaces_by_box(surfaces, *_face_box(lo, hi, axis, side), tol)
        if not found:
            raise RuntimeError(f"scene geometry: no surface found for face group {gname}")
        tags[gname] = gmsh.model.addPhysicalGroup(2, found, tag0 + k)
        gmsh.model.setPhysicalName(2, tags[gname], gname)
    return tags


BOX_FACES = {"x0": (0, 0), "x1": (0, 1), "y0": (1, 0), "y1": (1, 1), "z0": (2, 0), "z1": (2, 1)}


def triaxial_cube(side_m: float = 0.02, mesh_size_m: float | None = None) -> SceneMesh:
    """The triaxial specimen: a cube [0, L]^3, L = ``side_m`` (paper: 20 mm; 10, 20, 40 m for
    the size-effect tests).

    Groups: region "solid" (tag 1); faces "x0", "x1", "y0", "y1", "z0", "z1" (the planes
    x = 0, x = L, ...). Tetrahedra of size ``mesh_size_m`` (default L / 8).
    """
    side = _positive("side_m", side_m)
    h = _positive("mesh_size_m", mesh_size_m) if mesh_size_m is not None else side / 8.0
    with gmsh_session("triaxial_cube") as gmsh:
        vol = gmsh.model.occ.addBox(0.0, 0.0, 0.0, side, side, side)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(3, [vol], REGION_TAG0)
        gmsh.model.setPhysicalName(3, REGION_TAG0, "solid")
        box_face_groups(gmsh, np.zeros(3), np.full(3, side), BOX_FACES, FACE_TAG0, 1e-4 * side)
        _mesh_3d(gmsh, h)
        return extract_scene_mesh(
            "triaxial_cube",
            meta={"side_m": side, "mesh_size_m": h, "solid_volume_m3": side**3},
        )


def _set_size_field(gmsh, formula: str) -> None:
    """Mesh size from a MathEval field of x, y, z (m), used alone (no size from points/boundary)."""
    f = gmsh.model.mesh.field.add("MathEval")
    gmsh.model.mesh.field.setString(f, "F", formula)
    gmsh.model.mesh.field.setAsBackgroundMesh(f)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)


def _add_group(gmsh, dim: int, entities: list[int], tag: int, name: str) -> None:
    if not entities:
        raise RuntimeError(f"scene geometry: no entity found for group {name}")
    gmsh.model.addPhysicalGroup(dim, sorted(entities), tag)
    gmsh.model.setPhysicalName(dim, tag, name)


PLATE_FACES = {"left": (0, 0), "right": (0, 1), "bottom": (1, 0), "top": (1, 1), "back": (2, 0),
               "front": (2, 1)}


def _plate_face_groups(gmsh, L: float, W: float, t: float, tol: float) -> None:
    """2-D groups of a notched L x W x t plate: its six planar sides (PLATE_FACES), and every
    other surface as "notch"."""
    surfaces = [s for _, s in gmsh.model.getEntities(2)]
    lo, hi = np.zeros(3), np.array([L, W, t])
    used: set[int] = set()
    for k, (gname, (axis, side)) in enumerate(PLATE_FACES.items()):
        found = surfaces_by_box(surfaces, *_face_box(lo, hi, axis, side), tol)
        used.update(found)
        _add_group(gmsh, 2, found, FACE_TAG0 + k, gname)
    _add_group(gmsh, 2, [s for s in surfaces if s not in used], FACE_TAG0 + len(PLATE_FACES), "notch")


def notch_plate(
    length_m: float = 0.2,
    width_m: float = 0.1,
    thickness_m: float = 0.01,
    notch_radius_m: float = 0.02,
    mesh_size_m: float = 0.004,
    notch_mesh_size_m: float = 0.001,
    line_mesh_size_m: float | None = None,
) -> SceneMesh:
    """The notch plate of the paper's section 4 (set-up in docs/model.md): x along the 200 mm length, y across the 100 mm width, z through
    the 10 mm thickness; a semicircular notch of radius R = 20 mm cut through the thickness into
    the edge y = width, centred at x = length / 2.

    Groups: region "solid"; faces "left" (x = 0, roller u_x = 0), "right" (x = length, traction
    1 MPa in +x), "notch" (the notch's half-cylinder), "bottom" (y = 0), "top" (y = width, both
    sides of the notch), "back" (z = 0), "front" (z = thickness). Line "monitor" from
    (L/2, 0, t/2) to the notch root (L/2, W - R, t/2). ``meta["points"]``: "pin_origin" (0, 0, 0)
    and "pin_top" (0, 0, t), where the notch problem's point restraints act. A 3-D plate (plane_axis None): the load is in-plane, and
    plane stress is what the 3-D solid gives. Tetrahedra: ``mesh_size_m`` far from the notch,
    graded linearly down to ``notch_mesh_size_m`` on it, and (``line_mesh_size_m``) down to
    that size on the plane x = length / 2 of the monitoring line, so that a reference sampled
    along the line is as fine there as at the root.
    """
    L = _positive("length_m", length_m)
    W = _positive("width_m", width_m)
    t = _positive("thickness_m", thickness_m)
    R = _positive("notch_radius_m", notch_radius_m)
    hmax = _positive("mesh_size_m", mesh_size_m)
    hmin = min(_positive("notch_mesh_size_m", notch_mesh_size_m), hmax)
    if not (2 * R < L and R < W):
        raise InputError(f"notch_plate: notch radius {R} m does not fit a {L} x {W} m plate")
    tol = 1e-4 * min(t, R)
    with gmsh_session("notch_plate") as gmsh:
        occ = gmsh.model.occ
        box = occ.addBox(0.0, 0.0, 0.0, L, W, t)
        cyl = occ.addCylinder(L / 2, W, 0.0, 0.0, 0.0, t, R)
        out, _ = occ.cut([(3, box)], [(3, cyl)])
        occ.synchronize()
        _add_group(gmsh, 3, [tag for _, tag in out], REGION_TAG0, "solid")
        _plate_face_groups(gmsh, L, W, t, tol)
        grade = 0.5  # size grows by 0.5 m per m away from the notch surface (and the line)
        size = f"min({hmax}, {hmin} + {grade} * max(0, sqrt((x-{L/2})^2 + (y-{W})^2) - {R}))"
        if line_mesh_size_m is not None:
            hl = _positive("line_mesh_size_m", line_mesh_size_m)
            size = f"min({size}, {hl} + {grade} * abs(x-{L/2}))"
        _set_size_field(gmsh, size)
        _mesh_3d(gmsh, hmax, 0.0)
        return extract_scene_mesh(
            "notch_plate",
            lines={"monitor": np.array([[L / 2, 0.0, t / 2], [L / 2, W - R, t / 2]])},
            meta={
                "length_m": L, "width_m": W, "thickness_m": t, "notch_radius_m": R,
                "notch_centre_m": [L / 2, W, 0.0], "mesh_size_m": hmax, "notch_mesh_size_m": hmin,
                "solid_volume_m3": (L * W - 0.5 * np.pi * R**2) * t,
                "points": {"pin_origin": [0.0, 0.0, 0.0], "pin_top": [0.0, 0.0, t]},
                "axes": "x along length, y across width, z through thickness",
            },
        )


def _planar_slice(gmsh, outline: list[tuple[float, float]], thickness: float) -> int:
    """A prism: the closed polygon ``outline`` in the xy plane extruded along z by ``thickness``."""
    occ = gmsh.model.occ
    pts = [occ.addPoint(x, y, 0.0) for x, y in outline]
    lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
    face = occ.addPlaneSurface([occ.addCurveLoop(lines)])
    ext = occ.extrude([(2, face)], 0.0, 0.0, thickness)
    return [tag for dim, tag in ext if dim == 3][0]


def _dam_profile(height: float, crest: float, up_slope: float, down_slope: float
                 ) -> tuple[float, float, float, float]:
    """x of upstream toe (0), upstream crest edge, downstream crest edge, downstream toe."""
    xu = up_slope * height
    return 0.0, xu, xu + crest, xu + crest + down_slope * height


def _dam_faces(gmsh, xs: tuple[float, float, float, float], height: float, thickness: float,
               tol: float) -> dict[str, list[int]]:
    """Classify the dam slice's boundary surfaces: foundation (y = 0), crest (y = H), upstream
    and downstream slopes, and the two out-of-plane faces back (z = 0) / front (z = t)."""
    x0, xu, xd, x1 = xs
    out: dict[str, list[int]] = {k: [] for k in ("foundation", "crest", "upstream", "downstream", "back", "front")}
    boundary = gmsh.model.getBoundary(gmsh.model.getEntities(3), combined=True, oriented=False)
    for _, s in boundary:
        b = np.array(gmsh.model.getBoundingBox(2, abs(s)))
        lo, hi = b[:3], b[3:]
        if hi[2] < tol:
            out["back"].append(abs(s))
        elif lo[2] > thickness - tol:
            out["front"].append(abs(s))
        elif hi[1] < tol:
            out["foundation"].append(abs(s))
        elif lo[1] > height - tol:
            out["crest"].append(abs(s))
        elif hi[0] <= xu + tol:
            out["upstream"].append(abs(s))
        elif lo[0] >= xd - tol:
            out["downstream"].append(abs(s))
        else:
            raise RuntimeError(f"dam geometry: unclassified boundary surface {s}")
    return out


def _dam_dimensions(height_m, crest_width_m, upstream_slope, downstream_slope, thickness_m,
                    particle_size_m, mesh_size_m) -> tuple[float, float, float, float, float, float]:
    """Checked dam section dimensions (H, crest, upstream and downstream slope h/v, slice
    thickness t, mesh size), m; with ``particle_size_m`` the slice thickness is rounded to a whole
    number (>= 3) of particles (the periodic slice needs three)."""
    H = _positive("height_m", height_m)
    crest = _positive("crest_width_m", crest_width_m)
    su, sd = _positive("upstream_slope", upstream_slope), _positive("downstream_slope", downstream_slope)
    t = _positive("thickness_m", thickness_m)
    if particle_size_m is not None:
        hp = _positive("particle_size_m", particle_size_m)
        t = max(3, int(round(t / hp))) * hp
    return H, crest, su, sd, t, _positive("mesh_size_m", mesh_size_m)


def _dam_meta(H: float, crest: float, su: float, sd: float, t: float, hmesh: float,
              xs: tuple[float, float, float, float]) -> dict:
    """The dimensions both dam scenes record in SceneMesh.meta."""
    x0, x1 = xs[0], xs[3]
    return {
        "height_m": H, "crest_width_m": crest, "upstream_slope_h_per_v": su,
        "downstream_slope_h_per_v": sd, "base_width_m": x1 - x0, "centre_line_x_m": 0.5 * (x0 + x1),
        "thickness_m": t, "mesh_size_m": hmesh, "solid_volume_m3": 0.5 * (crest + (x1 - x0)) * H * t,
        "axes": "x from upstream toe downstream, y up, z out of plane (plane strain)",
        "profile_source": "chosen (paper gives none): crest 10 m, slopes 1V:1.5H both sides",
    }


def dam_settlement(
    height_m: float = 45.0,
    n_layers: int = 10,
    crest_width_m: float = 10.0,
    upstream_slope: float = 1.5,
    downstream_slope: float = 1.5,
    thickness_m: float = 1.5,
    mesh_size_m: float = 3.0,
    particle_size_m: float | None = None,
) -> SceneMesh:
    """Rockfill dam cross-section for the staged-construction settlement scene (plane strain).

    Paper: 45 m high, built in 10 layers of 4.5 m, 0.5 m particles (Roadford Dam, UK). The paper
    gives no profile; chosen here, as realistic for a compacted rockfill dam of this height:
    crest 10 m wide, both slopes 1 (vertical) : 1.5 (horizontal) (rockfill stands at 1:1.3 to
    1:1.6), so the base is 10 + 2 * 1.5 * 45 = 145 m wide. x runs from the upstream toe (x = 0)
    downstream, y is up (foundation at y = 0), z is out of plane: a slice of ``thickness_m``
    (default 3 particles of 0.5 m) with plane_axis = 2 (u_z = 0 on "back"/"front" and
    everywhere: plane strain, exact for the slice). If ``particle_size_m`` is given the slice
    thickness is rounded to a whole number (>= 3) of particles.

    Groups: regions "layer_1" (bottom) .. "layer_10" (top), tags 1..10; faces "foundation"
    (y = 0), "crest", "upstream", "downstream", "back" (z = 0), "front" (z = t). Lines (at
    z = t/2): "vertical_1" on the centre line x_c from foundation to crest, "vertical_2" at
    x_c + crest/2 (the downstream crest edge, still inside every layer), "horizontal_1" at
    half height across the whole section.
    """
    if not (isinstance(n_layers, int) and n_layers >= 1):
        raise InputError(f"dam_settlement: n_layers must be a positive integer, got {n_layers!r}")
    H, crest, su, sd, t, hmesh = _dam_dimensions(height_m, crest_width_m, upstream_slope,
                                                 downstream_slope, thickness_m, particle_size_m,
                                                 mesh_size_m)
    xs = _dam_profile(H, crest, su, sd)
    x0, xu, xd, x1 = xs
    dh = H / n_layers
    tol = 1e-6 * H
    with gmsh_session("dam_settlement") as gmsh:
        occ = gmsh.model.occ
        vols = []
        for k in range(n_layers):
            ya, yb = k * dh, (k + 1) * dh
            outline = [(x0 + su * ya, ya), (x1 - sd * ya, ya), (x1 - sd * yb, yb), (x0 + su * yb, yb)]
            vols.append((3, _planar_slice(gmsh, outline, t)))
        occ.fragment(vols[:1], vols[1:])
        occ.synchronize()
        layer_of: dict[int, list[int]] = {}
        for _, v in gmsh.model.getEntities(3):
            yc = gmsh.model.occ.getCenterOfMass(3, v)[1]
            layer_of.setdefault(int(yc // dh), []).append(v)
        for k in range(n_layers):
            _add_group(gmsh, 3, layer_of.get(k, []), REGION_TAG0 + k, f"layer_{k + 1}")
        faces = _dam_faces(gmsh, xs, H, t, tol)
        for k, (name, ents) in enumerate(faces.items()):
            _add_group(gmsh, 2, ents, FACE_TAG0 + k, name)
        _mesh_3d(gmsh, min(hmesh, t * 2))
        xc = 0.5 * (x0 + x1)
        return extract_scene_mesh(
            "dam_settlement",
            lines={
                "vertical_1": np.array([[xc, 0.0, t / 2], [xc, H, t / 2]]),
                "vertical_2": np.array([[xc + crest / 2, 0.0, t / 2], [xc + crest / 2, H, t / 2]]),
                "horizontal_1": np.array([[x0 + su * H / 2, H / 2, t / 2], [x1 - sd * H / 2, H / 2, t / 2]]),
            },
            plane_axis=2,
            meta={**_dam_meta(H, crest, su, sd, t, hmesh, xs),
                  "n_layers": n_layers, "layer_height_m": dh},
        )


def dam_seismic(
    height_m: float = 45.0,
    crest_width_m: float = 10.0,
    upstream_slope: float = 1.5,
    downstream_slope: float = 1.5,
    thickness_m: float = 1.5,
    heel_size_m: float = 3.0,
    mesh_size_m: float = 3.0,
    particle_size_m: float | None = None,
) -> SceneMesh:
    """Bonded granular dam for the pseudo-static seismic scene (plane strain slice, plane_axis 2).

    Same profile and axes as :func:`dam_settlement` (the paper's dam; profile chosen, see there),
    one material. The heel is the upstream toe (x = 0, y = 0), where the paper's failure starts
    from 0.5 g: region "heel" is the triangle of the section within ``heel_size_m`` of the toe
    (tag 2, same material as "body", tag 1), and ``meta["points"]["heel_toe"]`` the toe point at
    mid-thickness. Faces as in :func:`dam_settlement`; lines "vertical_1" (centre line) and
    the point "crest_centre" (meta["points"]) for the centre-line displacement.
    """
    H, crest, su, sd, t, hmesh = _dam_dimensions(height_m, crest_width_m, upstream_slope,
                                                 downstream_slope, thickness_m, particle_size_m,
                                                 mesh_size_m)
    a = _positive("heel_size_m", heel_size_m)
    xs = _dam_profile(H, crest, su, sd)
    x0, xu, xd, x1 = xs
    if a >= su * H:
        raise InputError(f"dam_seismic: heel_size_m {a} must be smaller than the upstream slope's base {su * H}")
    tol = 1e-6 * H
    with gmsh_session("dam_seismic") as gmsh:
        occ = gmsh.model.occ
        body = _planar_slice(gmsh, [(x0, 0.0), (x1, 0.0), (xd, H), (xu, H)], t)
        cutter = occ.addBox(x0 - 1.0, -1.0, -1.0, a + 1.0, a + 1.0, t + 2.0)  # [.., a] x [.., a]
        occ.fragment([(3, body)], [(3, cutter)])
        occ.synchronize()
        outside = [(3, v) for _, v in gmsh.model.getEntities(3)
                   if min(gmsh.model.getBoundingBox(3, v)[:3]) < -0.5]  # cutter parts outside the dam
        occ.remove(outside, True)
        occ.synchronize()
        heel, rest = [], []
        for _, v in gmsh.model.getEntities(3):
            b = gmsh.model.getBoundingBox(3, v)
            (heel if b[3] <= x0 + a + tol and b[4] <= a + tol else rest).append(v)
        _add_group(gmsh, 3, rest, REGION_TAG0, "body")
        _add_group(gmsh, 3, heel, REGION_TAG0 + 1, "heel")
        faces = _dam_faces(gmsh, xs, H, t, tol)
        for k, (name, ents) in enumerate(faces.items()):
            _add_group(gmsh, 2, ents, FACE_TAG0 + k, name)
        _mesh_3d(gmsh, min(hmesh, t * 2))
        xc = 0.5 * (x0 + x1)
        return extract_scene_mesh(
            "dam_seismic",
            lines={"vertical_1": np.array([[xc, 0.0, t / 2], [xc, H, t / 2]])},
            plane_axis=2,
            meta={**_dam_meta(H, crest, su, sd, t, hmesh, xs), "heel_size_m": a,
                  "points": {"heel_toe": [x0, 0.0, t / 2], "crest_centre": [xc, H, t / 2]}},
        )


def notched_tension(
    length_m: float = 0.1,
    width_m: float = 0.05,
    thickness_m: float = 0.01,
    notch_depth_m: float = 0.01,
    notch_width_m: float = 0.002,
    mesh_size_m: float = 0.004,
) -> SceneMesh:
    """Single-edge-notched tension specimen (the paper gives no dimensions; chosen here as a
    common bonded-granular test piece): a bar 100 mm (x, the loading direction) x 50 mm (y) x
    10 mm (z) with a rectangular notch 2 mm wide and 10 mm deep (notch / width = 0.2) cut
    through the thickness into the edge y = 0 at mid-length x = 50 mm.

    Displacement control through the end faces: "left" (x = 0, held), "right" (x = length,
    pulled in +x). Other faces: "bottom" (y = 0, both sides of the notch), "top" (y = width),
    "back" (z = 0), "front" (z = t), "notch" (the notch's three faces). Region "solid". Line
    "ligament" from the notch tip (L/2, d, t/2) to (L/2, W, t/2): where the crack should run.
    3-D (plane_axis None).
    """
    L = _positive("length_m", length_m)
    W = _positive("width_m", width_m)
    t = _positive("thickness_m", thickness_m)
    d = _positive("notch_depth_m", notch_depth_m)
    b = _positive("notch_width_m", notch_width_m)
    hmesh = _positive("mesh_size_m", mesh_size_m)
    if not (d < W and b < L):
        raise InputError(f"notched_tension: notch {b} x {d} m does not fit a {L} x {W} m specimen")
    tol = 1e-4 * min(t, b)
    with gmsh_session("notched_tension") as gmsh:
        occ = gmsh.model.occ
        box = occ.addBox(0.0, 0.0, 0.0, L, W, t)
        notch = occ.addBox(L / 2 - b / 2, -t, -t, b, d + t, 3 * t)
        out, _ = occ.cut([(3, box)], [(3, notch)])
        occ.synchronize()
        _add_group(gmsh, 3, [tag for _, tag in out], REGION_TAG0, "solid")
        _plate_face_groups(gmsh, L, W, t, tol)
        _mesh_3d(gmsh, hmesh)
        return extract_scene_mesh(
            "notched_tension",
            lines={"ligament": np.array([[L / 2, d, t / 2], [L / 2, W, t / 2]])},
            meta={
                "length_m": L, "width_m": W, "thickness_m": t, "notch_depth_m": d,
                "notch_width_m": b, "notch_x_m": L / 2, "mesh_size_m": hmesh,
                "solid_volume_m3": (L * W - b * d) * t,
                "grips": {"held": "left", "pulled": "right", "direction": [1.0, 0.0, 0.0]},
                "dimensions_source": "chosen (paper gives none): 100 x 50 x 10 mm, notch 2 x 10 mm",
            },
        )


#: scene name -> builder (keyword arguments: dimensions in metres, mesh_size_m)
SCENES: dict[str, Callable[..., SceneMesh]] = {
    "triaxial_cube": triaxial_cube,
    "notch_plate": notch_plate,
    "notched_tension": notched_tension,
    "dam_settlement": dam_settlement,
    "dam_seismic": dam_seismic,
}
# the plane-strain slices (plane_axis 2) among them, whose thickness_m a method chooses
PLANE_SLICES = ("dam_settlement", "dam_seismic")


#: the verification suite's scene names -> the geometry they use
ALIASES = {"patch": "triaxial_cube", "notch": "notch_plate", "triaxial": "triaxial_cube",
           "large-triaxial": "triaxial_cube", "notched-tension": "notched_tension",
           "dam-settlement": "dam_settlement", "dam-seismic": "dam_seismic"}


def scene_geometry(name: str) -> str:
    """The :data:`SCENES` key for a geometry or verification scene name (InputError if unknown)."""
    key = ALIASES.get(name, name)
    if key not in SCENES:
        known = ", ".join(list(SCENES) + list(ALIASES))
        raise InputError(f"unknown scene {name!r} (known: {known})")
    return key


def build_scene(name: str, mesh_size_m: float | None = None, particle_size_m: float | None = None,
                **dims: float) -> SceneMesh:
    """Build scene ``name`` from :data:`SCENES`; ``particle_size_m`` goes to builders that adapt
    to it (the dam slices' thickness), ``mesh_size_m`` overrides the default tet size."""
    import inspect

    builder = SCENES[scene_geometry(name)]
    params = inspect.signature(builder).parameters
    kw = dict(dims)
    if mesh_size_m is not None:
        kw["mesh_size_m"] = mesh_size_m
    if particle_size_m is not None and "particle_size_m" in params:
        kw["particle_size_m"] = particle_size_m
    bad = [k for k in kw if k not in params]
    if bad:
        raise InputError(f"scene {name}: unknown option(s) {', '.join(bad)}")
    return builder(**kw)
