"""Numba kernels of the geometric preprocessing: which tetrahedron holds each voxel centre.

Serial on purpose: the first tetrahedron (lowest index) that contains a centre wins, so a centre
on a face shared by two tetrahedra gets the same owner on every run (bit-for-bit lattices). The
cost is the sum over tetrahedra of the voxel centres in each one's bounding box, O(N + M).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def rasterise_tets(points: np.ndarray, tetra: np.ndarray, origin: np.ndarray, h: float,
                   nx: int, ny: int, nz: int, rel_tol: float) -> np.ndarray:
    """Owner tetrahedron of every voxel centre ``origin + (i + 1/2, j + 1/2, k + 1/2) h``.

    points (N, 3) m, tetra (M, 4) node indices; returns (nx*ny*nz,) int64 in C order of (i, j, k),
    -1 for centres outside every tetrahedron. A centre is inside when all four barycentric
    coordinates are >= -rel_tol (a centre on the solid's surface counts as inside).
    """
    owner = np.full(nx * ny * nz, -1, dtype=np.int64)
    m = tetra.shape[0]
    for t in range(m):
        a = points[tetra[t, 0]]
        # columns: b - a, c - a, d - a
        j00 = points[tetra[t, 1], 0] - a[0]; j01 = points[tetra[t, 2], 0] - a[0]; j02 = points[tetra[t, 3], 0] - a[0]
        j10 = points[tetra[t, 1], 1] - a[1]; j11 = points[tetra[t, 2], 1] - a[1]; j12 = points[tetra[t, 3], 1] - a[1]
        j20 = points[tetra[t, 1], 2] - a[2]; j21 = points[tetra[t, 2], 2] - a[2]; j22 = points[tetra[t, 3], 2] - a[2]
        det = j00 * (j11 * j22 - j12 * j21) - j01 * (j10 * j22 - j12 * j20) + j02 * (j10 * j21 - j11 * j20)
        if det == 0.0:
            continue
        inv = 1.0 / det
        i00 = (j11 * j22 - j12 * j21) * inv; i01 = (j02 * j21 - j01 * j22) * inv; i02 = (j01 * j12 - j02 * j11) * inv
        i10 = (j12 * j20 - j10 * j22) * inv; i11 = (j00 * j22 - j02 * j20) * inv; i12 = (j02 * j10 - j00 * j12) * inv
        i20 = (j10 * j21 - j11 * j20) * inv; i21 = (j01 * j20 - j00 * j21) * inv; i22 = (j00 * j11 - j01 * j10) * inv
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        dims = (nx, ny, nz)
        for ax in range(3):
            cmin = min(points[tetra[t, 0], ax], points[tetra[t, 1], ax], points[tetra[t, 2], ax], points[tetra[t, 3], ax])
            cmax = max(points[tetra[t, 0], ax], points[tetra[t, 1], ax], points[tetra[t, 2], ax], points[tetra[t, 3], ax])
            lo[ax] = max(0, int(np.ceil((cmin - origin[ax]) / h - 0.5 - 1e-9)))
            hi[ax] = min(dims[ax] - 1, int(np.floor((cmax - origin[ax]) / h - 0.5 + 1e-9)))
        for i in range(lo[0], hi[0] + 1):
            px = origin[0] + (i + 0.5) * h - a[0]
            for j in range(lo[1], hi[1] + 1):
                py = origin[1] + (j + 0.5) * h - a[1]
                for k in range(lo[2], hi[2] + 1):
                    lin = (i * ny + j) * nz + k
                    if owner[lin] >= 0:
                        continue
                    pz = origin[2] + (k + 0.5) * h - a[2]
                    l1 = i00 * px + i01 * py + i02 * pz
                    l2 = i10 * px + i11 * py + i12 * pz
                    l3 = i20 * px + i21 * py + i22 * pz
                    if l1 >= -rel_tol and l2 >= -rel_tol and l3 >= -rel_tol and 1.0 - l1 - l2 - l3 >= -rel_tol:
                        owner[lin] = t
    return owner
