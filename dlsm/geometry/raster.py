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
                   nx: int, ny: int, nz: int, rel_tol: float, start: np.ndarray) -> np.ndarray:
    """Owner tetrahedron of every voxel centre ``origin + (start + (i, j, k) + 1/2) h`` of a
    window of nx x ny x nz voxels starting at voxel ``start`` (3,) int64 of the grid from
    ``origin`` (a window's centres are the whole grid's bit for bit).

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
            lo[ax] = max(0, int(np.ceil((cmin - origin[ax]) / h - 0.5 - 1e-9)) - start[ax])
            hi[ax] = min(dims[ax] - 1, int(np.floor((cmax - origin[ax]) / h - 0.5 + 1e-9)) - start[ax])
        for i in range(lo[0], hi[0] + 1):
            px = origin[0] + (start[0] + i + 0.5) * h - a[0]
            for j in range(lo[1], hi[1] + 1):
                py = origin[1] + (start[1] + j + 0.5) * h - a[1]
                for k in range(lo[2], hi[2] + 1):
                    lin = (i * ny + j) * nz + k
                    if owner[lin] >= 0:
                        continue
                    pz = origin[2] + (start[2] + k + 0.5) * h - a[2]
                    l1 = i00 * px + i01 * py + i02 * pz
                    l2 = i10 * px + i11 * py + i12 * pz
                    l3 = i20 * px + i21 * py + i22 * pz
                    if l1 >= -rel_tol and l2 >= -rel_tol and l3 >= -rel_tol and 1.0 - l1 - l2 - l3 >= -rel_tol:
                        owner[lin] = t
    return owner


@numba.njit(cache=True)
def _point_triangle_dist2(px, py, pz, t):
    """Squared distance from point p to the triangle t (3, 3) (closest point after Ericson,
    Real-Time Collision Detection 5.1.5: the Voronoi regions of vertices, edges, face)."""
    ax, ay, az = t[0, 0], t[0, 1], t[0, 2]
    abx, aby, abz = t[1, 0] - ax, t[1, 1] - ay, t[1, 2] - az
    acx, acy, acz = t[2, 0] - ax, t[2, 1] - ay, t[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = ax, ay, az
    else:
        bpx, bpy, bpz = px - t[1, 0], py - t[1, 1], pz - t[1, 2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - t[2, 0], py - t[2, 1], pz - t[2, 2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = t[1, 0], t[1, 1], t[1, 2]
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = t[2, 0], t[2, 1], t[2, 2]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            v = d1 / (d1 - d3)
            qx, qy, qz = ax + v * abx, ay + v * aby, az + v * abz
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            w = d2 / (d2 - d6)
            qx, qy, qz = ax + w * acx, ay + w * acy, az + w * acz
        elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
            w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx = t[1, 0] + w * (t[2, 0] - t[1, 0])
            qy = t[1, 1] + w * (t[2, 1] - t[1, 1])
            qz = t[1, 2] + w * (t[2, 2] - t[1, 2])
        else:
            den = 1.0 / (va + vb + vc)
            v, w = vb * den, vc * den
            qx, qy, qz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2


@numba.njit(cache=True)
def facet_cubes(tri: np.ndarray, origin: np.ndarray, h: float, cdims: np.ndarray,
                start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cube, facet) pairs: every cube of a window of cdims cubes per axis from cube ``start``
    (3,) of the grid of size h from ``origin`` whose open interior a facet's bounding box
    enters; cubes by their linear index in the window. tri (F, 3, 3) m. A facet lying on a
    grid plane touches no cube."""
    F = tri.shape[0]
    lo = np.empty((F, 3), dtype=np.int64)
    hi = np.empty((F, 3), dtype=np.int64)
    count = 0
    for f in range(F):
        n = 1
        for a in range(3):
            cmin = min(tri[f, 0, a], tri[f, 1, a], tri[f, 2, a])
            cmax = max(tri[f, 0, a], tri[f, 1, a], tri[f, 2, a])
            lo[f, a] = max(0, int(np.floor((cmin - origin[a]) / h + 1e-9)) - start[a])
            hi[f, a] = min(cdims[a] - 1, int(np.ceil((cmax - origin[a]) / h - 1e-9)) - 1 - start[a])
            n *= max(0, hi[f, a] - lo[f, a] + 1)
        count += n
    cube = np.empty(count, dtype=np.int64)
    fac = np.empty(count, dtype=np.int64)
    k = 0
    for f in range(F):
        for i in range(lo[f, 0], hi[f, 0] + 1):
            for j in range(lo[f, 1], hi[f, 1] + 1):
                for l in range(lo[f, 2], hi[f, 2] + 1):
                    cube[k] = (i * cdims[1] + j) * cdims[2] + l
                    fac[k] = f
                    k += 1
    return cube, fac


@numba.njit(cache=True, parallel=True)
def cut_cube_fractions(cubes: np.ndarray, ptr: np.ndarray, fac: np.ndarray, tri: np.ndarray,
                       l1_normal: np.ndarray, inside: np.ndarray, origin: np.ndarray, h: float,
                       cdims: np.ndarray, m: int, start: np.ndarray) -> np.ndarray:
    """The solid fraction of each of ``cubes`` (linear indices in the window of cdims cubes
    from cube ``start`` of the grid from ``origin``, :func:`facet_cubes`) from its m^3 sub-cubes: a
    sub-cube whose centre lies within half its plane-swept width w = (h/m) |n|_1 of the nearest
    facet (among the cube's facets fac[ptr[c]:ptr[c+1]]) holds 1/2 + s d / w of solid (the
    share a plane at distance d cuts off, exact for a plane along the grid), s = +1 where the
    centre is inside (``inside`` (cubes, m^3), the rasterised test); the others 1 or 0."""
    a = h / m
    out = np.empty(cubes.shape[0])
    for c in numba.prange(cubes.shape[0]):
        lin = cubes[c]
        ci = lin // (cdims[1] * cdims[2]) + start[0]
        cj = (lin // cdims[2]) % cdims[1] + start[1]
        ck = lin % cdims[2] + start[2]
        total = 0.0
        for s in range(m * m * m):
            si, sj, sk = s // (m * m), (s // m) % m, s % m
            px = origin[0] + (ci * m + si + 0.5) * a
            py = origin[1] + (cj * m + sj + 0.5) * a
            pz = origin[2] + (ck * m + sk + 0.5) * a
            best, w = np.inf, a
            for q in range(ptr[c], ptr[c + 1]):
                d2 = _point_triangle_dist2(px, py, pz, tri[fac[q]])
                if d2 < best:
                    best, w = d2, a * l1_normal[fac[q]]
            d = np.sqrt(best)
            sign = 1.0 if inside[c, s] else -1.0
            if d < 0.5 * w:
                total += 0.5 + sign * d / w
            elif inside[c, s]:
                total += 1.0
        out[c] = total / (m * m * m)
    return out
