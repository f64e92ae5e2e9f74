"""SceneMesh (plain arrays from dlsm.geometry) -> dolfinx mesh with its physical groups.

The SceneMesh is written into a gmsh *discrete* model (nodes, tetrahedra and triangles exactly as
given, one discrete entity per physical group) and imported with dolfinx's gmsh reader, which has
the same signature on dolfinx 0.5.2 and 0.9 (``compat.model_to_mesh``). This avoids the
version-dependent ``create_mesh``/``distribute_entity_data``/``meshtags_from_entities`` calls.
Only rank 0 builds the model; dolfinx distributes the mesh.

Also here: :func:`structured_box`, a SceneMesh of a box split into Kuhn tetrahedra (numpy only,
exact and fast), used for patch tests and the layered column.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np

from dlsm.geometry.mesh import SceneMesh, boundary_faces
from reference_fem import compat


@dataclass
class FEMMesh:
    """A dolfinx mesh with the scene's names.

    msh, cell_tags, facet_tags: dolfinx objects; groups: name -> (dim, tag) as in the SceneMesh;
    scene: the SceneMesh it came from (lines, plane_axis, meta); scene_cell: (num_cells_local,)
    index of each local dolfinx cell in ``scene.tetra`` (owned cells first, then ghosts).
    """

    msh: object
    cell_tags: object
    facet_tags: object
    groups: dict[str, tuple[int, int]]
    scene: SceneMesh
    scene_cell: np.ndarray

    @property
    def comm(self):
        return self.msh.comm

    @property
    def num_owned_cells(self) -> int:
        return self.msh.topology.index_map(self.msh.topology.dim).size_local

    def tag(self, name: str, dim: int) -> int:
        from dlsm.errors import InputError

        if name not in self.groups:
            raise InputError(f"scene {self.scene.name!r} has no group {name!r} (has {sorted(self.groups)})")
        gdim, tag = self.groups[name]
        if gdim != dim:
            raise InputError(f"group {name!r} of scene {self.scene.name!r} has dim {gdim}, expected {dim}")
        return tag


def _gmsh_begin():
    import gmsh

    if hasattr(gmsh, "isInitialized"):
        is_init = bool(gmsh.isInitialized())
    else:  # gmsh 4.8: an empty model list (or an error after finalize) means "not initialised"
        try:
            is_init = len(gmsh.model.list()) > 0
        except Exception:
            is_init = False
    if not is_init:
        gmsh.initialize()
        gmsh.option.setNumber("General.Terminal", 0)
    return gmsh, not is_init


def _build_discrete_model(gmsh, mesh: SceneMesh, name: str) -> None:
    gmsh.model.add(name)
    n_nodes = mesh.points.shape[0]
    node_tags = np.arange(1, n_nodes + 1, dtype=np.uint64)
    names_by_key = {v: k for k, v in mesh.groups.items()}
    elem_tag = 1
    first_volume = None
    for tag in np.unique(mesh.cell_tags):
        ent = gmsh.model.addDiscreteEntity(3)
        if first_volume is None:
            first_volume = ent
            gmsh.model.mesh.addNodes(3, ent, node_tags, np.ascontiguousarray(mesh.points, dtype=float).ravel())
        tets = mesh.tetra[mesh.cell_tags == tag]
        gmsh.model.mesh.addElementsByType(
            ent, 4, np.arange(elem_tag, elem_tag + len(tets), dtype=np.uint64), (tets + 1).astype(np.uint64).ravel()
        )
        elem_tag += len(tets)
        gmsh.model.addPhysicalGroup(3, [ent], int(tag))
        if (3, int(tag)) in names_by_key:
            gmsh.model.setPhysicalName(3, int(tag), names_by_key[(3, int(tag))])
    for tag in np.unique(mesh.facet_tags):
        ent = gmsh.model.addDiscreteEntity(2)
        tris = mesh.triangles[mesh.facet_tags == tag]
        gmsh.model.mesh.addElementsByType(
            ent, 2, np.arange(elem_tag, elem_tag + len(tris), dtype=np.uint64), (tris + 1).astype(np.uint64).ravel()
        )
        elem_tag += len(tris)
        gmsh.model.addPhysicalGroup(2, [ent], int(tag))
        if (2, int(tag)) in names_by_key:
            gmsh.model.setPhysicalName(2, int(tag), names_by_key[(2, int(tag))])


def to_dolfinx(mesh: SceneMesh, comm):
    """SceneMesh -> (msh, cell_tags, facet_tags), distributed over ``comm`` (the contract's call)."""
    fm = to_fem_mesh(mesh, comm)
    return fm.msh, fm.cell_tags, fm.facet_tags


def to_fem_mesh(mesh: SceneMesh, comm) -> FEMMesh:
    """SceneMesh -> :class:`FEMMesh` (dolfinx mesh, tags, names, cell map back to the scene)."""
    from dlsm.errors import InputError

    if mesh.tetra.size == 0:
        raise InputError(f"scene {mesh.name!r}: mesh has no tetrahedra")
    rank = comm.rank
    gmsh = None
    started = False
    model_name = f"reference_fem_{mesh.name}"
    previous = None
    if rank == 0:
        gmsh, started = _gmsh_begin()
        previous = gmsh.model.getCurrent() if not started else None
        _build_discrete_model(gmsh, mesh, model_name)
    try:
        msh, ct, ft = compat.model_to_mesh(gmsh.model if rank == 0 else None, comm, 0, gdim=3)
    finally:
        if rank == 0:
            gmsh.model.setCurrent(model_name)
            gmsh.model.remove()
            if previous:
                gmsh.model.setCurrent(previous)
            if started:
                gmsh.finalize()
    # dolfinx's gmsh reader concatenates the cells group by group in ascending tag order
    order = np.argsort(mesh.cell_tags, kind="stable")
    orig = np.asarray(msh.topology.original_cell_index, dtype=np.int64)
    scene_cell = order[orig]
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    msh.topology.create_connectivity(0, tdim)
    return FEMMesh(msh, ct, ft, dict(mesh.groups), mesh, scene_cell)


def structured_box(
    lengths_m: tuple[float, float, float],
    n: tuple[int, int, int],
    *,
    layers: int = 0,
    name: str = "box",
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> SceneMesh:
    """Box [o, o+L] split into n[0] x n[1] x n[2] cubes of 6 Kuhn tetrahedra each (conforming).

    Face groups "x0","x1","y0","y1","z0","z1" (tags 1..6). Regions: "solid" (tag 101) or, with
    ``layers = m > 0`` (n[2] divisible by m), "layer_1".."layer_m" bottom (z0) to top (tags 101..).
    Lines: "axis" through the centre along z.
    """
    L = np.asarray(lengths_m, float)
    o = np.asarray(origin_m, float)
    nx, ny, nz = (int(v) for v in n)
    xs = [o[i] + np.linspace(0.0, L[i], [nx, ny, nz][i] + 1) for i in range(3)]
    X, Y, Z = np.meshgrid(*xs, indexing="ij")
    pts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])

    def vid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    I, J, K = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    I, J, K = I.ravel(), J.ravel(), K.ravel()
    tets = []
    for perm in permutations(range(3)):
        corners = [np.zeros(3, int)]
        for ax in perm:
            c = corners[-1].copy()
            c[ax] = 1
            corners.append(c)
        tets.append(np.column_stack([vid(I + c[0], J + c[1], K + c[2]) for c in corners]))
    # (6, ncubes, 4) -> cube-major order
    tetra = np.stack(tets, axis=1).reshape(-1, 4).astype(np.int64)
    kcell = np.repeat(K, 6)
    groups: dict[str, tuple[int, int]] = {}
    if layers:
        if nz % layers:
            raise ValueError("n[2] must be divisible by layers")
        per = nz // layers
        cell_tags = (101 + kcell // per).astype(np.int32)
        for m in range(layers):
            groups[f"layer_{m + 1}"] = (3, 101 + m)
    else:
        cell_tags = np.full(len(tetra), 101, np.int32)
        groups["solid"] = (3, 101)
    bfaces = boundary_faces(tetra)
    tri_list, tag_list = [], []
    tol = 1e-9 * float(L.max())
    for t, (axis, side) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]):
        nm = f"{'xyz'[axis]}{side}"
        val = o[axis] + side * L[axis]
        on = np.all(np.abs(pts[bfaces][:, :, axis] - val) < tol, axis=1)
        tri_list.append(bfaces[on])
        tag_list.append(np.full(int(on.sum()), t + 1, np.int32))
        groups[nm] = (2, t + 1)
    c = o + 0.5 * L
    return SceneMesh(
        name=name,
        points=pts,
        tetra=tetra,
        cell_tags=cell_tags,
        triangles=np.concatenate(tri_list).astype(np.int64),
        facet_tags=np.concatenate(tag_list),
        groups=groups,
        lines={"axis": np.array([[c[0], c[1], o[2]], [c[0], c[1], o[2] + L[2]]])},
        meta={"lengths_m": tuple(L), "n": (nx, ny, nz), "layers": layers, "builder": "structured_box"},
    )
