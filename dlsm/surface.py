"""The surface of a lattice, from each particle's active bonds: the stress read-out's share of
the stencil bonds a particle lacks.

A particle of the 18-neighbour simple-cubic lattice that lacks stencil bonds (on the solid's
surface, on a layer's temporary top in staged construction, beside a broken bond) undercounts
its stress in Eq. 24 (by ~10-25 % for in-plane components) and shows a spurious normal stress.
Each lacking bond (unit n, length l) is given the force it would carry under the particle's
own least-squares strain eps, and its Eq. 24 share is added:
l^2 / (2 V') [k_n (n.eps n) n n + k_s sym((eps n - (n.eps n) n) n)] = (k_n A + k_s B) eps
(6x6, Voigt ``xx yy zz xy yz xz``, tensor shear components), applied by
:func:`dlsm.kernels.step.surface_stress_update`. Uniform strain then reads the bulk stress at
every particle. The forces are not changed (a force correction of the same kind, a "ghost
force", makes uniform strain an exact equilibrium but breaks the balance of the total force:
docs/model.md).

Particles are grouped by the set of stencil bonds they lack (a bit mask): the operators are
computed once per distinct set and looked up by code; code 0 is a full stencil.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dlsm.kernels import step
from dlsm.lattice import HALF_OFFSETS_18

STENCIL = np.concatenate([HALF_OFFSETS_18, -HALF_OFFSETS_18]).astype(np.int64)
_VOIGT = ((0, 0), (1, 1), (2, 2), (0, 1), (1, 2), (0, 2))


def _bit(offsets: np.ndarray) -> np.ndarray:
    return (offsets[..., 0] + 1) * 9 + (offsets[..., 1] + 1) * 3 + (offsets[..., 2] + 1)


FULL_MASK = int(np.bitwise_or.reduce(np.int64(1) << _bit(STENCIL)))


@dataclass
class SurfaceTables:
    """code (N,) int32 into the tables (0: full stencil); a, b (T,6,6) per unit k_n, k_s.
    The surface particles' interior neighbours (over active bonds), for the DC tangent of
    :func:`surface_tangent`: ``tangent_to`` (S,) the surface particles that have any,
    ``inner_row`` / ``inner_col`` (M,) pairs (position in tangent_to, interior neighbour),
    ``inner_count`` (S,)."""

    code: np.ndarray
    a: np.ndarray
    b: np.ndarray
    tangent_to: np.ndarray
    inner_row: np.ndarray
    inner_col: np.ndarray
    inner_count: np.ndarray


def surface_tangent(st) -> None:
    """A surface particle's Duncan-Chang tangent (E_t, nu_t, k_n, k_s, K_v) becomes the mean of
    its interior neighbours' (where it has any). Its own stress read-out is not traction
    consistent: at a loaded face it reads about half the applied pressure normal to the face and
    falls to the tensile floor along a triaxial shear, so its own tangent would put the face
    layer at failure early (docs/measurements.md, the volumetric model)."""
    t = st.surface
    if t.tangent_to.size == 0:
        return
    for name in ("E_t", "nu_t", "kn_p", "ks_p", "kv_p"):
        a = getattr(st, name)
        a[t.tangent_to] = np.bincount(t.inner_row, weights=a[t.inner_col],
                                      minlength=t.tangent_to.size) / t.inner_count


def direction_shares(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bond direction of the integer ``offsets`` (M,3) (units of h): its length^2 (units of
    h^2) and its Eq. 24 share (A, B) (M,6,6) per unit k_n, k_s, unit strain component and unit
    weight l^2 / (2 V') (the shares are linear in that weight)."""
    off = np.asarray(offsets, dtype=float).reshape(-1, 3)
    L2 = np.sum(off * off, axis=1)
    n = off / np.sqrt(L2)[:, None]
    E = np.zeros((6, 3, 3))  # the unit strain of each Voigt component (tensor shear)
    for c, (a, b) in enumerate(_VOIGT):
        E[c, a, b] = E[c, b, a] = 1.0
    en = np.einsum("cij,mj->mci", E, n)
    nen = np.einsum("mi,mci->mc", n, en)
    shear = en - nen[:, :, None] * n[:, None, :]
    i, j = np.array(_VOIGT).T
    A = np.einsum("mc,mr->mrc", nen, n[:, i] * n[:, j])
    B = 0.5 * np.einsum("mcr->mrc", shear[:, :, i] * n[:, None, j] + shear[:, :, j] * n[:, None, i])
    return L2, A, B


def stress_share(offsets: np.ndarray, h: float, volume: float,
                 coef: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) (6,6): the Eq. 24 share of bonds along the integer ``offsets`` (M,3) (units of h)
    of a particle of ``volume``, per unit k_n, k_s and unit strain component, each bond counted
    ``coef`` times (default once)."""
    L2, A, B = direction_shares(offsets)
    w = L2 * h * h / (2.0 * volume) * (1.0 if coef is None else np.asarray(coef, dtype=float))
    return np.einsum("m,mrc->rc", w, A), np.einsum("m,mrc->rc", w, B)


@lru_cache(maxsize=4096)
def _share_of_mask(mask: int, h: float, volume: float) -> tuple[np.ndarray, np.ndarray]:
    # a particle's lacking bonds are those of the stencil its mask does not hold; breakage
    # refreshes the tables often, with mostly the same few masks
    missing = STENCIL[(mask >> _bit(STENCIL)) & 1 == 0]
    return stress_share(missing, h, volume)


def surface_tables(st) -> SurfaceTables:
    """The surface codes and operator tables of a state's current active bonds (regular
    lattice: every particle of volume h^3)."""
    lat = st.lattice
    h = float(lat.spacing)
    N = st.n_particles
    if lat.boundary == "cells":
        return _cube_surface_tables(st)
    ccode, ctab = st.entry_geometry()
    mask = np.empty(N, dtype=np.int64)
    step.stencil_masks(st.nbr_ptr, ccode, ctab, h, mask)
    surf = mask != FULL_MASK
    uniq, inv = np.unique(mask[surf], return_inverse=True)
    code = np.zeros(N, dtype=np.int32)
    code[surf] = 1 + inv.astype(np.int32)
    vol = float(np.max(lat.volume)) if N else h ** 3
    a = np.zeros((uniq.size + 1, 6, 6))
    b = np.zeros((uniq.size + 1, 6, 6))
    for t, m in enumerate(uniq, start=1):
        a[t], b[t] = _share_of_mask(int(m), h, vol)
    # surface particle -> its interior neighbours over live entries
    rows = np.repeat(np.arange(N), np.diff(st.nbr_ptr))
    cols = np.asarray(st.nbr_idx, dtype=np.int64)
    ok = (ccode != ctab.shape[0] - 1) & (code[rows] != 0) & (code[cols] == 0)
    tangent_to, inner_row = np.unique(rows[ok], return_inverse=True)
    inner_count = np.bincount(inner_row, minlength=tangent_to.size).astype(float)
    return SurfaceTables(code, a, b, tangent_to, inner_row.astype(np.int64), cols[ok], inner_count)


def _cube_surface_tables(st) -> SurfaceTables:
    """A node lattice's read-out share: Eq. 24 over a particle's bonds of weight w_d (its
    cubes' share) and volume V' (its cubes' eighths) reads uniform strain exactly inside and on
    faces, but at edges and corners the bonds of one diagonal of a face lack their mirror and
    the particle reads a shear stress that is not there (and where the solid cuts cubes, the
    weights are fractions). Each stencil direction d is given the share (V'/h^3 - w_d) under
    the particle's own strain, so that every particle reads sum_d 1/(2 h^3) l^2 (...): the bulk
    stress, exactly, for uniform strain; zero where the stencil is the bulk's (w_d = 1,
    V' = h^3), and on flat faces where the mirrored bonds cancel. Broken bonds count as w_d = 0,
    as missing bonds do in the paper's lattice. Particles with the same coefficients share a
    table row."""
    lat = st.lattice
    h = float(lat.spacing)
    N = st.n_particles
    rows = np.repeat(np.arange(N), np.diff(st.nbr_ptr))
    ccode, ctab = st.entry_geometry()
    # each geometry row's stencil direction (-1: the dead row, or off the stencil)
    L = np.abs(ctab[:, 3])
    off = np.rint(ctab[:, :3] * L[:, None] / h).astype(np.int64)
    lookup = np.full(27, -1, dtype=np.int64)
    lookup[_bit(STENCIL)] = np.arange(STENCIL.shape[0])
    d_row = np.where(L > 0.0, lookup[_bit(off)], -1)
    d = d_row[ccode]
    ok = d >= 0
    w = np.zeros((N, STENCIL.shape[0]))
    w[rows[ok], d[ok]] = st.bond_w[np.asarray(st.nbr_bond, dtype=np.int64)[ok]]
    v = st.volume / h ** 3
    coef = v[:, None] - w
    surf = np.any(np.abs(coef) > 1e-12, axis=1) & (v > 0)
    key = np.round(np.column_stack([coef[surf], v[surf]]), 12)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    code = np.zeros(N, dtype=np.int32)
    code[surf] = 1 + inv.reshape(-1).astype(np.int32)
    # every row's share at once (stress_share over the stencil, linear in the coefficients)
    L2, A, B = direction_shares(STENCIL)
    w = uniq[:, :-1] * L2[None, :] / (2.0 * h * uniq[:, -1:])  # l^2 / (2 V') per direction
    a = np.zeros((uniq.shape[0] + 1, 6, 6))
    b = np.zeros((uniq.shape[0] + 1, 6, 6))
    a[1:] = np.einsum("tm,mrc->trc", w, A)
    b[1:] = np.einsum("tm,mrc->trc", w, B)
    none = np.zeros(0, dtype=np.int64)
    return SurfaceTables(code, a, b, none, none, none, np.zeros(0))
