"""The geometry of a problem as a :class:`SceneMesh` (gmsh), and the checks that need the mesh.

Both methods mesh the same description: the DLSM at its particle size (a slice is then 3
particles thick, the periodic plane-strain slice), the FEM at its element size (a slice one
element thick). A slice whose stages place layers by elevation is cut at those elevations, so
the FEM's cells never straddle a layer's top. No dolfinx, no engine.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from dlsm.errors import InputError
from dlsm.geometry.gmsh_model import extract_scene_mesh, gmsh_session, surfaces_by_box
from dlsm.geometry.mesh import SceneMesh
from dlsm.problem.spec import Problem

# gmsh .geo commands that run programs or other solvers: a problem file is data
GEO_FORBIDDEN = ("SystemCall", "Shell", "OnelabRun", "NonBlockingSystemCall")
SLICE_PARTICLES = 3  # the fewest particles across a periodic slice that wrap without doubling bonds


def _inside(poly: np.ndarray, x: float, y: float) -> bool:
    """Point in polygon (even-odd rule)."""
    inside = False
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


def _elevations(problem: Problem) -> list[float]:
    return sorted({s.below_m for s in problem.stages if s.below_m is not None})


def _slice(problem: Problem, mesh_size: float, thickness: float) -> SceneMesh:
    geo = problem.geometry
    polys = [np.array(r.outline) for r in geo.regions]
    allp = np.concatenate(polys)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = float(np.max(hi - lo))
    tol = 1e-6 * span
    with gmsh_session(problem.name) as gmsh:
        occ = gmsh.model.occ
        vols = []
        for poly in polys:
            pts = [occ.addPoint(x, y, 0.0) for x, y in poly]
            lines = [occ.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
            face = occ.addPlaneSurface([occ.addCurveLoop(lines)])
            vols += [(3, t) for d, t in occ.extrude([(2, face)], 0.0, 0.0, thickness) if d == 3]
        # cut at the stages' elevations (bands of the whole width), then keep what a region holds
        cuts = [e for e in _elevations(problem) if lo[1] + tol < e < hi[1] - tol]
        edges = [lo[1] - 1.0] + cuts + [hi[1] + 1.0]
        bands = [(3, occ.addBox(lo[0] - 1.0, a, -1.0, hi[0] - lo[0] + 2.0, b - a, thickness + 2.0))
                 for a, b in zip(edges[:-1], edges[1:])] if cuts else []
        owner: dict[int, list[int]] = {}
        if bands or len(vols) > 1:  # conforming pieces; each region's pieces from the fragment map
            _, pieces = occ.fragment(vols[:1], vols[1:] + bands)
            taken: set[int] = set()
            for k in range(len(vols)):
                for _, v in pieces[k]:
                    if v not in taken:  # overlapping regions: the earlier one holds the overlap
                        owner.setdefault(k, []).append(v)
                        taken.add(v)
            occ.synchronize()
            drop = [(3, v) for _, v in gmsh.model.getEntities(3) if v not in taken]
        else:
            occ.synchronize()
            owner, drop = {0: [vols[0][1]]}, []
        if drop:
            occ.remove(drop, recursive=True)
            occ.synchronize()
        for k, r in enumerate(geo.regions):
            if k not in owner:
                raise InputError(f"geometry.region {r.name!r}: its outline encloses no solid "
                                 "(overlapped by an earlier region?)", path=problem.source)
            gmsh.model.addPhysicalGroup(3, sorted(owner[k]), 1 + k)
            gmsh.model.setPhysicalName(3, 1 + k, r.name)
        boundary = [abs(s) for _, s in gmsh.model.getBoundary(
            gmsh.model.getEntities(3), combined=True, oriented=False)]
        faces = {"back": [s for s in boundary if gmsh.model.getBoundingBox(2, s)[5] < tol],
                 "front": [s for s in boundary if gmsh.model.getBoundingBox(2, s)[2] > thickness - tol]}
        for f in geo.faces:  # several boxes of one name: their union
            flo = np.array([*f.lo, -tol])
            fhi = np.array([*f.hi, thickness + tol])
            found = [s for s in surfaces_by_box(boundary, flo, fhi, tol)
                     if s not in faces["back"] and s not in faces["front"]]
            if not found:
                raise InputError(f"geometry.face {f.name!r}: no boundary surface lies inside its "
                                 f"box {list(f.lo)} .. {list(f.hi)}", path=problem.source)
            faces[f.name] = sorted(set(faces.get(f.name, [])) | set(found))
        for k, (name, ents) in enumerate(faces.items()):
            gmsh.model.addPhysicalGroup(2, sorted(ents), 101 + k)
            gmsh.model.setPhysicalName(2, 101 + k, name)
        gmsh.option.setNumber("Mesh.MeshSizeMax", min(mesh_size, 2 * thickness))
        gmsh.model.mesh.generate(3)
        return extract_scene_mesh(problem.name, plane_axis=2, meta={"thickness_m": thickness})


def _box(problem: Problem, mesh_size: float) -> SceneMesh:
    from dlsm.geometry.scenes import BOX_FACES, box_face_groups

    size = np.array(problem.geometry.size, dtype=float)
    with gmsh_session(problem.name) as gmsh:
        vol = gmsh.model.occ.addBox(0.0, 0.0, 0.0, *size)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(3, [vol], 1)
        gmsh.model.setPhysicalName(3, 1, "solid")
        box_face_groups(gmsh, np.zeros(3), size, BOX_FACES, 101, 1e-4 * size.min())  # OCC pads bounding boxes by 1e-7 m
        gmsh.option.setNumber("Mesh.MeshSizeMax", mesh_size)
        gmsh.model.mesh.generate(3)
        return extract_scene_mesh(problem.name, meta={"size_m": size.tolist()})


def check_geo_text(path: Path, seen: set | None = None) -> None:
    """Refuse a .geo that can run commands (GEO_FORBIDDEN), in it or in a file it includes."""
    seen = set() if seen is None else seen
    if path in seen:
        return
    seen.add(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    code = re.sub(r"//[^\n]*|/\*.*?\*/", "", text, flags=re.S)
    for word in GEO_FORBIDDEN:
        m = re.search(rf"\b{word}\b", code)
        if m:
            line = code[: m.start()].count("\n") + 1
            raise InputError(f"{word} runs a command: a problem's geometry is data, not a script "
                             "(remove it, or mesh the model yourself and give the .msh)",
                             path=str(path), line=line)
    for inc in re.findall(r'\bInclude\s+"([^"]+)"', code):
        sub = (path.parent / inc).resolve()
        if sub.is_file():
            check_geo_text(sub, seen)


def _file(problem: Problem, mesh_size: float) -> SceneMesh:
    path = problem.geometry.path
    assert path is not None
    if path.suffix.lower() == ".geo":
        check_geo_text(path)
    with gmsh_session(problem.name) as gmsh:
        try:
            gmsh.open(str(path))
        except Exception as exc:  # gmsh's own message: the file's line and what it could not read
            raise InputError(f"gmsh cannot read it ({str(exc).strip()[:200]})", path=str(path)) from None
        if path.suffix.lower() == ".geo":
            gmsh.option.setNumber("Mesh.MeshSizeMax", mesh_size)
            gmsh.model.mesh.generate(3)
        mesh = extract_scene_mesh(problem.name, plane_axis=problem.geometry.plane_axis)
    if mesh.tetra.shape[0] == 0:
        raise InputError("no tetrahedra in a 3-D physical group (name the solid's volumes)",
                         path=str(path))
    return mesh


def build_geometry(problem: Problem, mesh_size_m: float, particle_size_m: float | None = None) -> SceneMesh:
    """The problem's solid meshed at ``mesh_size_m``, with its monitoring lines and points; a
    slice is SLICE_PARTICLES * ``particle_size_m`` thick for the lattice, one element
    (``mesh_size_m``) for the FEM."""
    geo = problem.geometry
    if geo.kind == "slice":
        t = SLICE_PARTICLES * particle_size_m if particle_size_m else mesh_size_m
        mesh = _slice(problem, mesh_size_m, t)
    elif geo.kind == "box":
        mesh = _box(problem, mesh_size_m)
    elif geo.kind == "scene":
        from dlsm.geometry.scenes import PLANE_SLICES, build_scene

        kw = dict(geo.params)
        if particle_size_m is None and geo.scene in PLANE_SLICES:
            kw.setdefault("thickness_m", mesh_size_m)  # the FEM's slice: one element through
        try:
            mesh = build_scene(geo.scene, mesh_size_m=mesh_size_m, particle_size_m=particle_size_m,
                               **kw)
        except TypeError as exc:
            raise InputError(f"geometry.params: {exc}", path=problem.source) from None
    else:
        mesh = _file(problem, mesh_size_m)
    z_mid = 0.5 * float(mesh.meta.get("thickness_m", 0.0))

    def to3(p):
        return np.array([*p, z_mid] if len(p) == 2 else p, dtype=float)

    for name, (a, b) in problem.lines.items():
        mesh.lines[name] = np.stack([to3(a), to3(b)])
    if problem.points:
        mesh.meta.setdefault("points", {}).update({k: to3(v).tolist() for k, v in problem.points.items()})
    check_groups(problem, mesh)
    return mesh


def cell_stage(problem: Problem, mesh: SceneMesh, centroids: np.ndarray, region_tag: np.ndarray) -> np.ndarray:
    """(n,) int: the stage that places each cell or particle (by its 3-D group's tag and the
    elevation of ``centroids``); -1 where no stage does. Without stages: 0 everywhere."""
    n = centroids.shape[0]
    if not problem.stages:
        return np.zeros(n, dtype=np.int64)
    stage = np.full(n, -1, dtype=np.int64)
    span = float(np.ptp(mesh.points, axis=0).max())
    z = centroids[:, problem.vertical]
    for k, s in enumerate(problem.stages):
        hit = np.zeros(n, bool)
        for g in s.groups:
            hit |= region_tag == mesh.groups[g][1]
        if s.below_m is not None:
            hit |= z <= s.below_m + 1e-6 * span
        stage[hit & (stage < 0)] = k
    return stage


POINT_TOL_M = 1e-7  # a point restraint's distance to its mesh vertex (reference_fem PointFixed)


def check_groups(problem: Problem, mesh: SceneMesh) -> None:
    """Every group the problem names exists with the right dimension; every region has a
    material; the stages place every cell."""
    src = problem.source
    have = {d: sorted(n for n, (dim, _) in mesh.groups.items() if dim == d) for d in (2, 3)}

    def need(name: str, dim: int, key: str) -> None:
        if mesh.groups.get(name, (0,))[0] != dim:
            kind = "3-D group (region)" if dim == 3 else "face group"
            raise InputError(f"{key}: no {kind} {name!r} in the geometry (have "
                             f"{', '.join(have[dim]) or 'none'})", path=src)

    for i, m in enumerate(problem.materials):
        for g in m.groups:
            need(g, 3, f"material[{i + 1}].groups")
    for g in have[3]:
        try:
            problem.material_of(g)
        except KeyError:
            raise InputError(f"material: region {g!r} has no material", path=src) from None
    for i, r in enumerate(problem.restraints):
        if r.point is None:
            need(r.group, 2, f"restraint[{i + 1}].group")
            continue
        d = float(np.min(np.linalg.norm(mesh.points - np.asarray(r.point), axis=1)))
        if d > POINT_TOL_M:  # the FEM holds a mesh vertex: the point must be one
            raise InputError(f"restraint[{i + 1}].point: no mesh vertex at {list(r.point)} (the "
                             f"nearest is {d:.3g} m away); put a point restraint on a corner of "
                             "the geometry", path=src)
    for i, ld in enumerate(problem.loads):
        if ld.kind in ("traction", "pressure"):
            need(ld.group, 2, f"load[{i + 1}].group")
    for i, s in enumerate(problem.stages):
        for g in s.groups:
            need(g, 3, f"stage[{i + 1}].groups")
    if problem.stages:
        cen = mesh.points[mesh.tetra].mean(axis=1)
        st = cell_stage(problem, mesh, cen, mesh.cell_tags)
        if np.any(st < 0):
            top = cen[st < 0, problem.vertical].max()
            raise InputError(f"stage: the stages leave {int(np.count_nonzero(st < 0))} cells "
                             f"unplaced (up to elevation {top:.4g} m): place them by groups or "
                             "below", path=src)
