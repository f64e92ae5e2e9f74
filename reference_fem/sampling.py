"""Point evaluation and line samples of FEM fields, the same answer in serial and under MPI.

Every rank locates the points in its owned cells; the results are gathered and every rank gets
the full (n_points, ...) arrays. Where a point lies on a face shared by several cells, the cell
with the smallest *scene* cell index (SceneMesh order, independent of the partition) is used for
cell-wise (DG0) values, so serial and parallel runs pick the same cell. Points outside the mesh
give NaN.
"""

from __future__ import annotations

import numpy as np

from reference_fem import compat
from reference_fem.mesh import FEMMesh


def line_points(p0, p1, n: int) -> np.ndarray:
    """n equally spaced points from p0 to p1 (both included), (n, 3) m."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    s = np.linspace(0.0, 1.0, int(n))
    return p0[None, :] + s[:, None] * (p1 - p0)[None, :]


def locate(fm: FEMMesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point: (local owned cell index or -1, scene cell index or a huge number)."""
    msh = fm.msh
    pts = np.ascontiguousarray(points, float).reshape(-1, 3)
    tree = compat.bb_tree(msh)
    coll = compat.colliding_cells(msh, tree, pts)
    n_owned = fm.num_owned_cells
    big = np.iinfo(np.int64).max
    local = np.full(len(pts), -1, np.int64)
    key = np.full(len(pts), big, np.int64)
    for i in range(len(pts)):
        cells = np.asarray(coll.links(i))
        cells = cells[cells < n_owned]
        if cells.size:
            sc = fm.scene_cell[cells]
            j = int(np.argmin(sc))
            local[i] = cells[j]
            key[i] = sc[j]
    return local, key


def _choose(fm: FEMMesh, key: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Combine per-rank candidate values: the rank whose candidate cell has the smallest key."""
    from mpi4py import MPI

    comm = fm.comm
    if comm.size == 1:
        return values
    key = np.ascontiguousarray(key, dtype=np.int64)
    best = np.empty_like(key)
    comm.Allreduce(key, best, op=MPI.MIN)
    mine = (key == best) & (key != np.iinfo(np.int64).max)
    # ties (same scene cell on two ranks) cannot happen for owned cells: each cell has one owner
    contrib = np.ascontiguousarray(np.where(mine.reshape((-1,) + (1,) * (values.ndim - 1)), values, 0.0))
    total = np.empty_like(contrib)
    comm.Allreduce(contrib, total, op=MPI.SUM)
    cnt = np.ascontiguousarray(mine.astype(np.int64))
    found_n = np.empty_like(cnt)
    comm.Allreduce(cnt, found_n, op=MPI.SUM)
    found = found_n > 0
    total[~found] = np.nan
    return total


def eval_function(fm: FEMMesh, u, points: np.ndarray) -> np.ndarray:
    """Values of a dolfinx Function at points, (n, value_size); NaN outside the mesh."""
    pts = np.ascontiguousarray(points, float).reshape(-1, 3)
    local, key = locate(fm, pts)
    vs = int(np.prod(u.ufl_shape)) if u.ufl_shape else 1
    vals = np.full((len(pts), vs), np.nan)
    ok = local >= 0
    if ok.any():
        vals[ok] = np.asarray(u.eval(pts[ok], local[ok].astype(np.int32))).reshape(int(ok.sum()), vs)
    return _choose(fm, key, vals)


def eval_cells(fm: FEMMesh, cell_values: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Per-owned-cell values (n_owned, ...) sampled at points, (n, ...); NaN outside."""
    pts = np.ascontiguousarray(points, float).reshape(-1, 3)
    local, key = locate(fm, pts)
    cv = np.asarray(cell_values, float)
    vals = np.full((len(pts),) + cv.shape[1:], np.nan)
    ok = local >= 0
    vals[ok] = cv[local[ok]]
    return _choose(fm, key, vals)


def sample_lines(fm: FEMMesh, u, cell_stress_pa: np.ndarray | None = None, n: int = 101,
                 names: list[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Samples along the scene's monitoring lines: for each line name a dict with ``points``
    (n, 3) m, ``s_m`` (distance from the line start), ``u_m`` (n, 3) and, with cell stresses
    given, ``stress_pa`` (n, 3, 3) tension positive (the containing cell's value)."""
    out = {}
    for name, ends in fm.scene.lines.items():
        if names is not None and name not in names:
            continue
        pts = line_points(ends[0], ends[1], n)
        rec = {"points": pts, "s_m": np.linalg.norm(pts - pts[0], axis=1), "u_m": eval_function(fm, u, pts)}
        if cell_stress_pa is not None:
            rec["stress_pa"] = eval_cells(fm, cell_stress_pa, pts)
        out[name] = rec
    return out
