"""The one place where reference_fem branches on the dolfinx version (0.5.2 on Debian 12, 0.9.0 on
Debian 13). Every call whose signature or return type differs between them goes through a
function here; the rest of the package calls dolfinx only through APIs that are the same on both
(listed in the project's notes: ``locate_dofs_topological``, ``dirichletbc``, ``fem.form``,
``fem.petsc.assemble_*``, ``fem.Constant``, ``Function.interpolate``, ``compute_colliding_cells``,
``Function.eval``, ``meshtags``, KSP/PC through petsc4py).

Run here: dolfinx 0.5.2 (Debian 12). The 0.9 branches follow the measured table of API
differences (same names as dolfinx 0.9.0's Python layer).
"""

from __future__ import annotations

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc  # noqa: F401  (0.9 needs the explicit import; harmless on 0.5.2)
import dolfinx.geometry
import dolfinx.io

from dlsm.memory import allow_mmap

allow_mmap()  # dolfinx has loaded PETSc, which turns glibc's mmap of large blocks off

DOLFINX_VERSION: tuple[int, int, int] = tuple(int(p) for p in dolfinx.__version__.split(".")[:3])  # type: ignore[assignment]
#: True from dolfinx 0.7 on (fem.functionspace with shape tuples, ndarray dofmaps, petsc_vec ...)
NEW_API: bool = DOLFINX_VERSION >= (0, 7, 0)


# ------------------------------------------------------------------------------ function spaces
def function_space(msh, family: str, degree: int, shape: tuple[int, ...] = ()):
    """Scalar (shape ``()``), vector (``(3,)``) or tensor (``(3, 3)``) space of ``family``/``degree``."""
    if NEW_API:
        return dolfinx.fem.functionspace(msh, (family, degree, shape) if shape else (family, degree))
    if shape == ():
        return dolfinx.fem.FunctionSpace(msh, (family, degree))
    if len(shape) == 1:
        return dolfinx.fem.VectorFunctionSpace(msh, (family, degree), dim=shape[0])
    return dolfinx.fem.TensorFunctionSpace(msh, (family, degree), shape=shape)


def vector_space(msh, degree: int):
    """Continuous Lagrange displacement space of ``degree`` with 3 components."""
    return function_space(msh, "Lagrange", degree, (3,))


def dg0_space(msh, shape: tuple[int, ...] = ()):
    """Piecewise constant space (one value, vector or tensor per cell)."""
    return function_space(msh, "DG", 0, shape)


def quadrature_rule(msh, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference points (nq, tdim) and weights (nq,) of basix's default rule of ``degree`` on the
    mesh's cell: the rule of a quadrature element and of a dx with matching metadata (same call
    in basix 0.5 and 0.9)."""
    import basix

    cell = getattr(basix.CellType, msh.topology.cell_type.name)
    pts, wts = basix.make_quadrature(cell, degree)
    return np.asarray(pts, dtype=np.float64), np.asarray(wts, dtype=np.float64)


def quadrature_space(msh, degree: int, shape: tuple[int, ...] = ()):
    """Space of values at the points of the default rule of ``degree`` (scalar, or blocked with
    ``shape``: block size prod(shape), one block per point). 0.5.2: ufl's Quadrature
    FiniteElement/TensorElement; 0.9: basix.ufl.quadrature_element."""
    if NEW_API:
        import basix.ufl

        el = basix.ufl.quadrature_element(msh.topology.cell_type.name, value_shape=tuple(shape),
                                          scheme="default", degree=degree)
        return dolfinx.fem.functionspace(msh, el)
    import ufl

    cell = msh.ufl_cell()
    if shape == ():
        el = ufl.FiniteElement("Quadrature", cell, degree, quad_scheme="default")
    elif len(shape) == 1:
        el = ufl.VectorElement("Quadrature", cell, degree, dim=shape[0], quad_scheme="default")
    else:
        el = ufl.TensorElement("Quadrature", cell, degree, shape=tuple(shape), quad_scheme="default")
    return dolfinx.fem.FunctionSpace(msh, el)


def mixed_space(msh, parts: list[tuple[str, int, tuple[int, ...]]]):
    """Mixed space of (family, degree, shape) parts, e.g. Taylor-Hood
    [("Lagrange", 2, (3,)), ("Lagrange", 1, ())]. 0.5.2: ufl.MixedElement of ufl elements;
    0.9: basix.ufl.mixed_element of basix.ufl.element."""
    if NEW_API:
        import basix.ufl

        cell = msh.topology.cell_type.name
        els = [basix.ufl.element(f, cell, d, shape=tuple(sh) if sh else None) for f, d, sh in parts]
        return dolfinx.fem.functionspace(msh, basix.ufl.mixed_element(els))
    import ufl

    cell = msh.ufl_cell()
    els = []
    for f, d, sh in parts:
        if not sh:
            els.append(ufl.FiniteElement(f, cell, d))
        elif len(sh) == 1:
            els.append(ufl.VectorElement(f, cell, d, dim=sh[0]))
        else:
            els.append(ufl.TensorElement(f, cell, d, shape=tuple(sh)))
    return dolfinx.fem.FunctionSpace(msh, ufl.MixedElement(els))


# ------------------------------------------------------------------------------ dofmaps, vectors
def dofmap_list(V) -> np.ndarray:
    """Cell -> dof-block table as a (num_cells_local, dofs_per_cell) int32 array."""
    dm = V.dofmap.list
    if hasattr(dm, "array") and not isinstance(dm, np.ndarray):
        arr = np.asarray(dm.array)
        return arr.reshape(-1, V.dofmap.dof_layout.num_dofs)
    return np.asarray(dm)


def geometry_dofmap(msh) -> np.ndarray:
    """Cell -> geometry node table, (num_cells_local, nodes_per_cell)."""
    dm = msh.geometry.dofmap
    if hasattr(dm, "array") and not isinstance(dm, np.ndarray):
        return np.asarray(dm.array).reshape(-1, dm.links(0).size)
    return np.asarray(dm)


def petsc_vec(u):
    """The PETSc vector behind a ``dolfinx.fem.Function`` (shares memory with ``u.x.array``)."""
    if NEW_API:
        return u.x.petsc_vec
    return u.vector


def norm_l2(u) -> float:
    """Euclidean norm of a Function's owned dof values (global over ranks)."""
    if NEW_API:
        import dolfinx.la

        return float(dolfinx.la.norm(u.x))
    return float(u.x.norm())


# ------------------------------------------------------------------------------ mesh import
def model_to_mesh(model, comm, rank: int, gdim: int = 3):
    """gmsh model -> (mesh, cell_tags, facet_tags); the model lives on ``rank`` only."""
    if DOLFINX_VERSION >= (0, 10, 0):  # renamed module, returns a named tuple
        from dolfinx.io import gmsh as gmsh_io

        data = gmsh_io.model_to_mesh(model, comm, rank, gdim=gdim)
        return data.mesh, data.cell_tags, data.facet_tags
    from dolfinx.io import gmshio

    out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    return out[0], out[1], out[2]


def cell_diameter(msh, cells: np.ndarray) -> np.ndarray:
    """Largest edge length h of the given local cells (dolfinx's ``h``)."""
    cells = np.asarray(cells, dtype=np.int32)
    tdim = msh.topology.dim
    if NEW_API:
        return np.asarray(msh.h(tdim, cells))
    return np.asarray(dolfinx.cpp.mesh.h(getattr(msh, "_mesh", msh), tdim, cells))


# ------------------------------------------------------------------------------ point location
def bb_tree(msh):
    """Bounding-box tree of the mesh cells."""
    tdim = msh.topology.dim
    if NEW_API:
        return dolfinx.geometry.bb_tree(msh, tdim)
    return dolfinx.geometry.BoundingBoxTree(msh, tdim)


def colliding_cells(msh, tree, points: np.ndarray):
    """Adjacency list point -> local cells that contain it (``links(i)``)."""
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if NEW_API:
        cand = dolfinx.geometry.compute_collisions_points(tree, pts)
    else:
        cand = dolfinx.geometry.compute_collisions(tree, pts)
    return dolfinx.geometry.compute_colliding_cells(msh, cand, pts)


# ------------------------------------------------------------------------------ expressions, output
def interpolation_points(V) -> np.ndarray:
    """Reference interpolation points of V's element (method in 0.5, property later)."""
    ip = V.element.interpolation_points
    return ip() if callable(ip) else ip


def expression_eval(expr, msh, cells: np.ndarray) -> np.ndarray:
    """Evaluate a ``dolfinx.fem.Expression`` on local cells."""
    cells = np.asarray(cells, dtype=np.int32)
    if NEW_API:
        return expr.eval(msh, cells)
    return expr.eval(cells)


def write_meshtags(xdmf, tags, msh) -> None:
    """Write mesh tags to an open XDMFFile."""
    if NEW_API:
        xdmf.write_meshtags(tags, msh.geometry)
    else:
        xdmf.write_meshtags(tags)


def petsc_options_kwargs(prefix: str) -> dict:
    """Extra keyword for ``LinearProblem``/``NonlinearProblem`` (0.10 requires a prefix)."""
    return {"petsc_options_prefix": prefix} if DOLFINX_VERSION >= (0, 10, 0) else {}


def version_string() -> str:
    return dolfinx.__version__


class _JitNoise:
    """logging filter: drop the INFO lines that 0.5.2's ffcx/cffi JIT compile writes to the root
    logger (``running build_ext``, the gcc command lines); everything else passes."""

    def filter(self, record) -> bool:
        if record.levelno > 20:
            return True
        msg = record.getMessage()
        return not (msg.startswith("running build_ext") or msg.startswith("building '") or "libffcx_" in msg
                    or "x86_64-linux-gnu-gcc" in msg or msg.startswith("compiling"))


def silence_jit_info() -> None:
    """Install the filter once on the root logger (only records logged to the root logger)."""
    import logging

    root = logging.getLogger()
    if not any(isinstance(f, _JitNoise) for f in root.filters):
        root.addFilter(_JitNoise())


silence_jit_info()
