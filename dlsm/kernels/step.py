"""The explicit step's kernels (Eqs. 11-25): geometry tables, local strain, bond forces,
the per-particle update (force sum, fabric stress, Duncan-Chang update, integration) and the
surface particles' stress share. Conventions: :mod:`dlsm.kernels`."""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN
from dlsm.kernels import JIT, bond_vector, corner_sign, sym_mul
from dlsm.material.duncan_chang import dc_tangent
from dlsm.material.duncan_chang import principal_material_kpa_sym as principal_kpa
from dlsm.springs import particle_constants


# --------------------------------------------------------------------------------------------
# bond geometry: least-squares inverses, per-CSR-entry geometry, geometry tables
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **JIT)
def ls_inverse(nbr_ptr, nbr_bond, bcode, btab, bond_state, bw, ainv):
    """ainv[i] (6 comps) = inverse of A_i = sum_j w_ij d_ij d_ij^T over particle i's ACTIVE bonds,
    d_ij = x0_j - x0_i = l0 n (m, btab[bcode[b]] = (n, l0)), w_ij = bw[b] the bond's weight
    (Lattice.bond_weight: 1 on the paper's lattice, the share of solid around the bond on a
    node lattice, so a sliver of a cut cube weighs what it holds). A rank-deficient A (fewer than three independent bonds, e.g. after
    fracture) gets ainv = 0: that particle contributes no local strain (documented choice)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        a00 = 0.0
        a11 = 0.0
        a22 = 0.0
        a01 = 0.0
        a12 = 0.0
        a02 = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            b = nbr_bond[k]
            if bond_state[b] != BOND_ACTIVE:
                continue
            g = bcode[b]
            L = btab[g, 3]
            w = bw[b]
            d0 = L * btab[g, 0]
            d1 = L * btab[g, 1]
            d2 = L * btab[g, 2]
            a00 += w * d0 * d0
            a11 += w * d1 * d1
            a22 += w * d2 * d2
            a01 += w * d0 * d1
            a12 += w * d1 * d2
            a02 += w * d0 * d2
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        tr = (a00 + a11 + a22) / 3.0
        if tr <= 0.0 or det <= 1e-9 * tr * tr * tr:
            for c in range(6):
                ainv[i, c] = 0.0
            continue
        inv = 1.0 / det
        ainv[i, 0] = c00 * inv
        ainv[i, 1] = (a00 * a22 - a02 * a02) * inv
        ainv[i, 2] = (a00 * a11 - a01 * a01) * inv
        ainv[i, 3] = c01 * inv
        ainv[i, 4] = (a02 * a01 - a00 * a12) * inv
        ainv[i, 5] = c02 * inv

@numba.njit(parallel=True, **JIT)
def placed_cube_shares(bond_i, bond_j, l0, h, pcell, cells, frac, placed, bw, cubes):
    """A node lattice under staged construction: bw[b] = the sum of the fractions of the placed
    cubes holding bond b over the cubes holding it inside the solid (4 for an axial bond, 2 for
    a face diagonal); cubes[p] = the sum of the fractions of the placed cubes at p (its volume
    is cubes / 8 h^3). A cube is placed when its 8 corners are."""
    for b in prange(bond_i.shape[0]):
        i = bond_i[b]
        j = bond_j[b]
        s = 0.0
        for a in range(8):
            c = pcell[i, a]
            if c < 0 or not placed[c]:
                continue
            for q in range(8):
                if cells[c, q] == j:
                    s += frac[c]
                    break
        bw[b] = s / (4.0 if l0[b] < 1.2 * h else 2.0)
    for p in prange(pcell.shape[0]):
        s = 0.0
        for a in range(8):
            c = pcell[p, a]
            if c >= 0 and placed[c]:
                s += frac[c]
        cubes[p] = s


@numba.njit(**JIT)
def geometry_table(bgeo_bits, max_rows, btab_bits, t_start, bcode):
    """Distinct rows of the bond geometry bgeo (B, 4) (compared bit for bit, as uint64 views)
    into btab_bits[:T], after the ``t_start`` rows it holds already (a table made chunk by
    chunk), and bcode[b] = the row of bond b; returns T, or -1 if there are more than
    max_rows."""
    nb = bgeo_bits.shape[0]
    t_n = t_start
    last = 0
    for b in range(nb):
        hit = -1
        if t_n > 0 and (bgeo_bits[b, 0] == btab_bits[last, 0] and bgeo_bits[b, 1] == btab_bits[last, 1]
                        and bgeo_bits[b, 2] == btab_bits[last, 2] and bgeo_bits[b, 3] == btab_bits[last, 3]):
            hit = last
        else:
            for t in range(t_n):
                if (bgeo_bits[b, 0] == btab_bits[t, 0] and bgeo_bits[b, 1] == btab_bits[t, 1]
                        and bgeo_bits[b, 2] == btab_bits[t, 2] and bgeo_bits[b, 3] == btab_bits[t, 3]):
                    hit = t
                    break
        if hit < 0:
            if t_n == max_rows:
                return -1
            for c in range(4):
                btab_bits[t_n, c] = bgeo_bits[b, c]
            hit = t_n
            t_n += 1
        bcode[b] = hit
        last = hit
    return t_n

@numba.njit(parallel=True, **JIT)
def csr_codes(nbr_ptr, nbr_idx, nbr_bond, bcode, n_rows, ccode):
    """ccode[k] = bcode[b] for CSR entry k of particle i at the bond's i end, bcode[b] + n_rows
    at its j end: rows of the signed table (btab; -btab), the entry's (s n, s l0), s = +1 at the i end."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            c = bcode[nbr_bond[k]]
            ccode[k] = c if nbr_idx[k] > i else c + n_rows

@numba.njit(parallel=True, **JIT)
def csr_live_codes(nbr_bond, bond_state, ccode, dead, out):
    """out[k] = ccode[k] where entry k's bond is active, else ``dead`` (the geometry table's
    last row, zeros): the per-particle gathers then skip dead entries without reading
    bond_state."""
    for k in prange(ccode.shape[0]):
        out[k] = ccode[k] if bond_state[nbr_bond[k]] == BOND_ACTIVE else dead


# --------------------------------------------------------------------------------------------
# local strain (rate) by least squares, symmetric part (Eqs. 18-19)
# --------------------------------------------------------------------------------------------
@numba.njit(inline="always", **JIT)
def _ls_store(i, s00, s01, s02, s10, s11, s12, s20, s21, s22, ainv, out):
    """out[i] = sym(S A_i^-1), S = sum (f_j - f_i) d^T (Eqs. 18-19)."""
    b00 = ainv[i, 0]
    b11 = ainv[i, 1]
    b22 = ainv[i, 2]
    b01 = ainv[i, 3]
    b12 = ainv[i, 4]
    b02 = ainv[i, 5]
    # G = S A^-1 (A^-1 symmetric)
    g00 = s00 * b00 + s01 * b01 + s02 * b02
    g11 = s10 * b01 + s11 * b11 + s12 * b12
    g22 = s20 * b02 + s21 * b12 + s22 * b22
    g01 = s00 * b01 + s01 * b11 + s02 * b12
    g10 = s10 * b00 + s11 * b01 + s12 * b02
    g12 = s10 * b02 + s11 * b12 + s12 * b22
    g21 = s20 * b01 + s21 * b11 + s22 * b12
    g02 = s00 * b02 + s01 * b12 + s02 * b22
    g20 = s20 * b00 + s21 * b01 + s22 * b02
    out[i, 0] = g00
    out[i, 1] = g11
    out[i, 2] = g22
    out[i, 3] = 0.5 * (g01 + g10)
    out[i, 4] = 0.5 * (g12 + g21)
    out[i, 5] = 0.5 * (g02 + g20)

@numba.njit(parallel=True, **JIT)
def local_strain(nbr_ptr, nbr_idx, nbr_bond, ccode, ctab, bw, field, ainv, out):
    """Least-squares local strain (rate), with the entry geometry ctab[ccode[k]] = (s n, s l0)
    (State.entry_geometry: the live codes, where an entry whose bond is not active has the
    table's last row, all zeros, and is skipped) (Eqs. 18-19):
    out[i] = sym(G_i), G_i = argmin sum_j w_ij |(f_j - f_i) - G d_ij|^2
    = (sum w_ij (f_j-f_i) d^T) A_i^-1 (w_ij = bw[b], A_i as ls_inverse).

    ``field`` is the velocity (m/s -> strain rate, 1/s; incremental form) or the displacement
    (m -> strain; total form). Tension positive."""
    n = nbr_ptr.shape[0] - 1
    dead = ctab.shape[0] - 1
    for i in prange(n):
        s00 = 0.0
        s01 = 0.0
        s02 = 0.0
        s10 = 0.0
        s11 = 0.0
        s12 = 0.0
        s20 = 0.0
        s21 = 0.0
        s22 = 0.0
        f0 = field[i, 0]
        f1 = field[i, 1]
        f2 = field[i, 2]
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            g = ccode[k]
            if g == dead:
                continue
            j = nbr_idx[k]
            w = bw[nbr_bond[k]]
            d0, d1, d2 = bond_vector(ctab, g)
            g0 = w * (field[j, 0] - f0)
            g1 = w * (field[j, 1] - f1)
            g2 = w * (field[j, 2] - f2)
            s00 += g0 * d0
            s01 += g0 * d1
            s02 += g0 * d2
            s10 += g1 * d0
            s11 += g1 * d1
            s12 += g1 * d2
            s20 += g2 * d0
            s21 += g2 * d1
            s22 += g2 * d2
        _ls_store(i, s00, s01, s02, s10, s11, s12, s20, s21, s22, ainv, out)


# --------------------------------------------------------------------------------------------
# bond forces (Eqs. 11, 14-20) and breakage
# --------------------------------------------------------------------------------------------
@numba.njit(inline="always", **JIT)
def _bond_force(b, g, i, j, geo, field, strain, kn_p, ks_p, bw, scale):
    """(F_n, F_s) of bond b = (i, j) for ``field`` and ``strain`` (the increment, or the total
    force; see bond_forces), with geometry row geo[g] = (n, l0) (bgeo with g = b, or a geometry
    table with g = the bond's code) and weight bw[b] (Lattice.bond_weight)."""
    nx = geo[g, 0]
    ny = geo[g, 1]
    nz = geo[g, 2]
    L = geo[g, 3]
    # Eqs. 15-16: normal relative velocity (or displacement)
    dn = (nx * (field[j, 0] - field[i, 0]) + ny * (field[j, 1] - field[i, 1])
          + nz * (field[j, 2] - field[i, 2]))
    # Eq. 19: bond strain = mean of the particles' local strains
    e00 = 0.5 * (strain[i, 0] + strain[j, 0])
    e11 = 0.5 * (strain[i, 1] + strain[j, 1])
    e22 = 0.5 * (strain[i, 2] + strain[j, 2])
    e01 = 0.5 * (strain[i, 3] + strain[j, 3])
    e12 = 0.5 * (strain[i, 4] + strain[j, 4])
    e02 = 0.5 * (strain[i, 5] + strain[j, 5])
    # Eq. 18: w = eps_b . n l, shear part w - (w . n) n
    w0 = (e00 * nx + e01 * ny + e02 * nz) * L
    w1 = (e01 * nx + e11 * ny + e12 * nz) * L
    w2 = (e02 * nx + e12 * ny + e22 * nz) * L
    wn = w0 * nx + w1 * ny + w2 * nz
    # Eqs. 12, 20: bond stiffness = mean of the two particles' values, times its cell share
    kn = 0.5 * (kn_p[i] + kn_p[j]) * bw[b] * scale
    ks = 0.5 * (ks_p[i] + ks_p[j]) * bw[b] * scale
    # Eqs. 11, 17
    return kn * dn, ks * (w0 - wn * nx), ks * (w1 - wn * ny), ks * (w2 - wn * nz)

@numba.njit(inline="always", **JIT)
def _bond_update(b, g, i, j, geo, field, strain, kn_p, ks_p, bw, bforce, scale, incremental):
    """bforce[b] += (incremental) or = (total) :func:`_bond_force`."""
    fn, s0, s1, s2 = _bond_force(b, g, i, j, geo, field, strain, kn_p, ks_p, bw, scale)
    if incremental:
        bforce[b, 0] += fn
        bforce[b, 1] += s0
        bforce[b, 2] += s1
        bforce[b, 3] += s2
    else:
        bforce[b, 0] = fn
        bforce[b, 1] = s0
        bforce[b, 2] = s1
        bforce[b, 3] = s2

@numba.njit(inline="always", **JIT)
def _normal_deformation(b, g, i, j, btab, u, un_ref):
    """u_n = n . (u_j - u_i) - un_ref[b] of bond b = (i, j) with geometry row btab[g] (m,
    elongation positive; Eq. 14, small-strain form, counted from the bond's placement)."""
    return (btab[g, 0] * (u[j, 0] - u[i, 0]) + btab[g, 1] * (u[j, 1] - u[i, 1])
            + btab[g, 2] * (u[j, 2] - u[i, 2]) - un_ref[b])


@numba.njit(parallel=True, **JIT)
def normal_deformations(bond_i, bond_j, bcode, btab, u, un_ref, out):
    """out[b] = u_n of every bond (:func:`_normal_deformation`): the breakage measure."""
    for b in prange(bond_i.shape[0]):
        out[b] = _normal_deformation(b, bcode[b], bond_i[b], bond_j[b], btab, u, un_ref)


@numba.njit(inline="always", **JIT)
def _coded_bond(b, i, j, bcode, btab, bond_state, field, strain, kn_p, ks_p, bw, bforce, scale,
                incremental, fracture, u, un_ref, un_star, just_broken):
    """Bond b = (i, j)'s update as :func:`bond_forces` (Eqs. 11, 14-20; breakage check first if
    fracture) with its geometry btab[bcode[b]] = (n, l0). Returns 1 if it broke, else 0."""
    g = bcode[b]
    if fracture:
        # Eq. 11: the spring holds only while u_n < u_n*
        if _normal_deformation(b, g, i, j, btab, u, un_ref) >= un_star[b]:
            bond_state[b] = BOND_BROKEN
            just_broken[b] = 1
            for c in range(4):
                bforce[b, c] = 0.0
            return 1
    _bond_update(b, g, i, j, btab, field, strain, kn_p, ks_p, bw, bforce, scale, incremental)
    return 0

@numba.njit(parallel=True, **JIT)
def bond_forces(bond_i, bond_j, bcode, btab, bond_state, field, strain, kn_p, ks_p, bw, bforce,
                scale, incremental, fracture, u, un_ref, un_star, just_broken):
    """Update the normal force F_n (N, tension positive) and shear force vector F_s (N) of every
    active bond (bforce rows), with the bond geometry btab[bcode[b]] = (n, l0)
    (State.geometry_codes). Returns the number of bonds that broke in this call.

    incremental (Eqs. 11, 17): F_n += k_n (n . (v_j - v_i)) dt, F_s += k_s l (P_n eps_dot_b n) dt
        with field = velocities, strain = local strain rates, scale = dt.
    total: F_n = k_n n . (u_j - u_i), F_s = k_s l P_n eps_b n with field = displacements,
        strain = local strains, scale = 1 (the linear-elastic check of the incremental form).
    k_n, k_s of the bond: mean of its two particles' values (Eqs. 12, 20) times its weight bw
    (Lattice.bond_weight: 1, or its cubes' share in a node lattice); eps_b = mean of the two
    particles' local strains (Eq. 19); P_n = I - n n^T removes the normal part (Eq. 18).
    fracture: before the update, a bond whose normal deformation u_n = n . (u_j - u_i) - un_ref
    (Eq. 14, small-strain form, counted from the bond's placement) reaches un_star (m) breaks:
    normal and shear spring together, forces set to zero, state BOND_BROKEN for good."""
    nbroken = 0
    for b in prange(bond_i.shape[0]):
        if bond_state[b] != BOND_ACTIVE:
            continue
        nbroken += _coded_bond(b, bond_i[b], bond_j[b], bcode, btab, bond_state, field, strain,
                               kn_p, ks_p, bw, bforce, scale, incremental, fracture, u, un_ref,
                               un_star, just_broken)
    return nbroken


# --------------------------------------------------------------------------------------------
# per particle: force sum, fabric stress (Eq. 24), DC update (Eqs. 2-10, 12, 20), integration
# (Eqs. 21-23)
# --------------------------------------------------------------------------------------------
@numba.njit(inline="always", **JIT)
def _integrate(i, f0, f1, f2, dof_fixed, v_presc, m_inert, chi, dt, v, u):
    minv = dt / m_inert[i]
    for c in range(3):
        a = f0 if c == 0 else (f1 if c == 1 else f2)
        if dof_fixed[i, c]:
            vc = v_presc[i, c]
        else:
            vc = v[i, c]
            if chi > 0.0 and vc != 0.0:  # Eq. 23, local non-viscous damping
                a -= chi * abs(a) * (1.0 if vc > 0.0 else -1.0)
            vc += a * minv  # Eq. 21
        v[i, c] = vc
        u[i, c] += vc * dt  # Eq. 22

@numba.njit(inline="always", **JIT)
def _dc_update(i, stress, packed, alpha3d, E_t, nu_t, kn_p, ks_p, kv_p, dc_flags, volumetric):
    """Particle i's DC update from its stress (Pa, tension +): compression-positive kPa
    principal stresses, (E_t, nu_t) (Eqs. 2-5, 10), k_n, k_s (Eqs. 12, 20) and the volumetric
    modulus K_v (dlsm.springs.particle_constants)."""
    sig1, sig3 = principal_kpa(
        stress[i, 0], stress[i, 1], stress[i, 2], stress[i, 3], stress[i, 4],
        stress[i, 5])
    e_kpa, nu, fl = dc_tangent(sig1, sig3, packed)
    e_pa = e_kpa * 1000.0
    kn, ks, kv = particle_constants(e_pa, nu, alpha3d, volumetric)
    E_t[i] = e_pa
    nu_t[i] = nu
    kn_p[i] = kn
    ks_p[i] = ks
    kv_p[i] = kv
    dc_flags[i] = fl

@numba.njit(parallel=True, **JIT)
def volumetric_force(nbr_ptr, nbr_idx, nbr_bond, ccode, ctab, bw, ainv, volume, pvol, tens, vforce,
                     vscale):
    """vforce[i] = the force on particle i of the volumetric energy sum_p 1/2 K_v,p V_p eps_v,p^2
    (N), with P_p = K_v,p eps_v,p (pvol, Pa, tension +) and eps_v,p = sum_q w_pq . (u_q - u_p),
    w_pq = bw_pq A_p^-1 d_pq (local_strain's weighted least squares, bw the bond's weight):
    f_i = -dW/du_i = sum over i's neighbours p of bw_ip T_p d_ip + T_i sum_q bw_iq d_iq,
    T_p = V_p P_p A_p^-1 (tens, first pass; the second term vanishes inside the solid).
    vscale[i] = the sum of the terms' 1-norms (N), the volumetric share of the
    unbalanced-force ratio's scale. A pass of its own: inlined into particle_update it cost
    twice as much (register pressure in the fused loop)."""
    n = nbr_ptr.shape[0] - 1
    dead = ctab.shape[0] - 1
    for p in prange(n):
        sp = volume[p] * pvol[p]
        for r in range(6):
            tens[p, r] = sp * ainv[p, r]
    for i in prange(n):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        m = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            g = ccode[k]
            if g == dead:
                continue
            w = bw[nbr_bond[k]]
            d0, d1, d2 = bond_vector(ctab, g)
            d0 *= w
            d1 *= w
            d2 *= w
            c0 += d0
            c1 += d1
            c2 += d2
            a0, a1, a2 = sym_mul(tens, nbr_idx[k], d0, d1, d2)
            f0 += a0
            f1 += a1
            f2 += a2
            m += abs(a0) + abs(a1) + abs(a2)
        a0, a1, a2 = sym_mul(tens, i, c0, c1, c2)
        vforce[i, 0] = f0 + a0
        vforce[i, 1] = f1 + a1
        vforce[i, 2] = f2 + a2
        vscale[i] = m + abs(a0) + abs(a1) + abs(a2)


@numba.njit(inline="always", **JIT)
def _entry_force(F, s0, s1, s2, ctab, g):
    """The force (N) a bond with normal force F and shear force vector s puts on the particle
    of CSR entry geometry ctab[g] = (s n, s l0): F n + s at the bond's i end, F (-n) - s at its j
    end."""
    if ctab[g, 3] >= 0.0:
        return F * ctab[g, 0] + s0, F * ctab[g, 1] + s1, F * ctab[g, 2] + s2
    return F * ctab[g, 0] - s0, F * ctab[g, 1] - s1, F * ctab[g, 2] - s2

@numba.njit(parallel=True, **JIT)
def particle_update(nbr_ptr, nbr_idx, nbr_bond, ccode, ctab, bforce, fext, volume,
                    active, dof_fixed, v_presc, m_inert, chi, dt, v, u, force, stress,
                    surface, do_stress, do_dc, do_integrate, packed, zone, alpha3d, E_t, nu_t,
                    kn_p, ks_p, dc_flags, volumetric, vforce, pvol, kv_p):
    """Per particle, with the live entry geometry ctab[ccode[k]] = (s n, s l0)
    (State.entry_geometry; bonds that are not active are skipped). For each particle i
    (independent of the others, so race-free):

    force[i] = fext[i] + sum over its bonds of (+-)(F_n n + F_s)   (gathered, N)
        [+ vforce[i], the volumetric energy's force (volumetric: volumetric_force)]
    do_stress: stress[i] = 1/(2 V_i') sum l0 sym((F_n n + F_s) (x) n)   (Eq. 24, Pa, tension +)
        + surface[i], the share of the bonds a surface particle lacks (surface_stress_update)
        [+ pvol[i] I, the volumetric stress]
    do_dc: (sigma1, sigma3) = compression-positive kPa principal stresses
        (:func:`principal_kpa`), (E_t, nu_t) = dc_tangent (Eqs. 2-5, 10), kn_p, ks_p, kv_p =
        particle_constants(E_t, nu_t, alpha3d, volumetric) (Eqs. 12, 20 and the volumetric
        split); dc_flags[i] = that call's cap flags.
    do_integrate: v += (F - chi |F| sgn(v)) dt / m (Eqs. 21, 23, per component; chi = 0 gives
        Eq. 21), or v = v_presc on restrained components; u += v dt (Eq. 22). Inactive
        particles (not placed yet) stay at rest."""
    dead = ctab.shape[0] - 1
    for i in prange(nbr_ptr.shape[0] - 1):
        f0 = fext[i, 0]
        f1 = fext[i, 1]
        f2 = fext[i, 2]
        if do_stress:
            s00 = 0.0
            s11 = 0.0
            s22 = 0.0
            s01 = 0.0
            s12 = 0.0
            s02 = 0.0
            for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
                g = ccode[k]
                if g == dead:
                    continue
                b = nbr_bond[k]
                nx = ctab[g, 0]
                ny = ctab[g, 1]
                nz = ctab[g, 2]
                g0, g1, g2 = _entry_force(bforce[b, 0], bforce[b, 1], bforce[b, 2], bforce[b, 3],
                                          ctab, g)
                f0 += g0
                f1 += g1
                f2 += g2
                L = abs(ctab[g, 3])  # Eq. 24
                g0 *= L
                g1 *= L
                g2 *= L
                s00 += g0 * nx
                s11 += g1 * ny
                s22 += g2 * nz
                s01 += g0 * ny + g1 * nx
                s12 += g1 * nz + g2 * ny
                s02 += g0 * nz + g2 * nx
            pv = 0.0
            if volumetric:
                f0 += vforce[i, 0]
                f1 += vforce[i, 1]
                f2 += vforce[i, 2]
                pv = pvol[i]
            force[i, 0] = f0
            force[i, 1] = f1
            force[i, 2] = f2
            c = 0.5 / volume[i]
            stress[i, 0] = c * s00 + surface[i, 0] + pv
            stress[i, 1] = c * s11 + surface[i, 1] + pv
            stress[i, 2] = c * s22 + surface[i, 2] + pv
            stress[i, 3] = 0.5 * c * s01 + surface[i, 3]
            stress[i, 4] = 0.5 * c * s12 + surface[i, 4]
            stress[i, 5] = 0.5 * c * s02 + surface[i, 5]
            if active[i] and do_dc:
                _dc_update(i, stress, packed[zone[i]], alpha3d, E_t, nu_t, kn_p, ks_p, kv_p,
                           dc_flags, volumetric)
        else:
            for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
                g = ccode[k]
                if g == dead:
                    continue
                b = nbr_bond[k]
                g0, g1, g2 = _entry_force(bforce[b, 0], bforce[b, 1], bforce[b, 2], bforce[b, 3],
                                          ctab, g)
                f0 += g0
                f1 += g1
                f2 += g2
            if volumetric:
                f0 += vforce[i, 0]
                f1 += vforce[i, 1]
                f2 += vforce[i, 2]
            force[i, 0] = f0
            force[i, 1] = f1
            force[i, 2] = f2
        if do_integrate and active[i]:
            _integrate(i, f0, f1, f2, dof_fixed, v_presc, m_inert, chi, dt, v, u)


@numba.njit(parallel=True, **JIT)
def gathered_force(nbr_ptr, nbr_idx, nbr_bond, ccode, ctab, bond_i, bond_j, bcode, btab, field,
                   strain, kn_p, ks_p, bw, volumetric, vforce, force):
    """force[i] = sum over particle i's active bonds of (+-)(F_n n + F_s), each bond's total
    force (:func:`_bond_force`, scale 1) computed where it is gathered, at both its ends
    [+ vforce[i] where volumetric]: bond_forces then particle_update's force sum without the
    (B, 4) bond forces in memory (the matrix-free product, dlsm.operations.internal_force).
    The bond is evaluated as bond_forces does, from its own (i, j) and btab[bcode[b]]."""
    dead = ctab.shape[0] - 1
    for i in prange(nbr_ptr.shape[0] - 1):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            g = ccode[k]
            if g == dead:
                continue
            b = nbr_bond[k]
            F, s0, s1, s2 = _bond_force(b, bcode[b], bond_i[b], bond_j[b], btab, field, strain,
                                        kn_p, ks_p, bw, 1.0)
            g0, g1, g2 = _entry_force(F, s0, s1, s2, ctab, g)
            f0 += g0
            f1 += g1
            f2 += g2
        if volumetric:
            f0 += vforce[i, 0]
            f1 += vforce[i, 1]
            f2 += vforce[i, 2]
        force[i, 0] = f0
        force[i, 1] = f1
        force[i, 2] = f2


# --------------------------------------------------------------------------------------------
# surface particles: the share of Eq. 24 of the bonds they lack
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **JIT)
def stencil_masks(nbr_ptr, ccode, ctab, h, mask):
    """mask[i]: the bits ((o_x+1) 9 + (o_y+1) 3 + (o_z+1)) of the integer offsets o (in units of
    the spacing h) of particle i's active bonds (dlsm.surface; entry geometry ctab[ccode[k]] as
    local_strain's)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        m = 0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            g = ccode[k]
            L = abs(ctab[g, 3])
            if L == 0.0:
                continue
            ox = int(np.rint(L * ctab[g, 0] / h))
            oy = int(np.rint(L * ctab[g, 1] / h))
            oz = int(np.rint(L * ctab[g, 2] / h))
            m |= np.int64(1) << np.int64((ox + 1) * 9 + (oy + 1) * 3 + (oz + 1))
        mask[i] = m


@numba.njit(parallel=True, **JIT)
def surface_stress_update(code, tab_a, tab_b, active, kn_p, ks_p, strain, scale, incremental,
                          surface):
    """surface[i] (+)= (k_n,i A + k_s,i B) strain[i] scale, (A, B) = tab_*[code[i]] (code 0:
    a full stencil, nothing): the Eq. 24 share of the stencil bonds particle i lacks, each
    given the force it would carry under the particle's own least-squares strain,
    f = k_n l (n.eps n) n + k_s l (eps n - (n.eps n) n) (dlsm.surface). Uniform strain then
    reads the bulk stress at every particle. Forces are unchanged: this is the stress read-out
    only (and what the DC update reads). incremental: strain = strain rate, scale = dt,
    accumulated; else strain = total strain."""
    for i in prange(code.shape[0]):
        c = code[i]
        if c == 0 or not active[i]:
            continue
        kn = kn_p[i] * scale
        ks = ks_p[i] * scale
        for r in range(6):
            acc = 0.0
            for q in range(6):
                acc += (kn * tab_a[c, r, q] + ks * tab_b[c, r, q]) * strain[i, q]
            if incremental:
                surface[i, r] += acc
            else:
                surface[i, r] = acc


# --------------------------------------------------------------------------------------------
# the volumetric energy's stress (pair springs at nu_b = min(nu, 1/4) plus K_v: dlsm.springs)
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **JIT)
def volumetric_stress(strain, kv_p, active, scale, incremental, pvol):
    """pvol[i] (+)= K_v,i tr(strain[i]) scale: the volumetric stress P = K_v eps_v (Pa, tension
    +) of each placed particle from its least-squares strain (rate) over its active bonds.
    incremental: strain = strain rate, scale = dt, accumulated (the tangent K_v of each step);
    else strain = total strain, scale = 1."""
    for i in prange(strain.shape[0]):
        if not active[i]:
            continue
        dp = kv_p[i] * ((strain[i, 0] + strain[i, 1] + strain[i, 2]) * scale)
        if incremental:
            pvol[i] += dp
        else:
            pvol[i] = dp


# --------------------------------------------------------------------------------------------
# the volumetric energy of a node lattice, cube by cube (Lattice.cells)
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **JIT)
def cube_pressure(cells, alive, kv_p, field, h, scale, incremental, cell_p):
    """cell_p[c] (+)= K_c div_c(field) scale (Pa, tension +) of every live cube c:
    div_c = 1/(4 h) sum over its corners a of s_a . field[a], the divergence of the trilinear
    interpolation at the cube's centre; K_c = the mean K_v of its corners. incremental: field
    = velocities, scale = dt, accumulated; else displacements, scale = 1, and dead cubes 0."""
    q = 0.25 / h
    for c in prange(cells.shape[0]):
        if not alive[c]:
            if not incremental:
                cell_p[c] = 0.0
            continue
        K = 0.0
        d = 0.0
        for a in range(8):
            p = cells[c, a]
            K += kv_p[p]
            sx, sy, sz = corner_sign(a)
            d += sx * field[p, 0] + sy * field[p, 1] + sz * field[p, 2]
        dp = 0.125 * K * d * q * scale
        if incremental:
            cell_p[c] += dp
        else:
            cell_p[c] = dp


@numba.njit(parallel=True, **JIT)
def cube_force(pcell, alive, frac, cell_p, h, vforce, vscale, pvol):
    """vforce[p] = -(h^2 / 4) sum over p's live cubes of phi_c P_c s_(p,c) (N), the force of the
    volumetric energy sum_c 1/2 phi_c K_c h^3 div_c^2 (phi_c = frac[c], the cube's solid
    fraction; uniform P on whole cubes gives a trilinear element's consistent nodal forces, so a
    surface particle balances its tributary traction exactly); vscale[p] the terms' 1-norm (N);
    pvol[p] = the phi-weighted mean P_c of p's live cubes (Pa, 0 without any), the particle's
    volumetric stress."""
    w = 0.25 * h * h
    for p in prange(pcell.shape[0]):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        m = 0.0
        sp = 0.0
        sw = 0.0
        for a in range(8):
            c = pcell[p, a]
            if c < 0 or not alive[c]:
                continue
            phi = frac[c]
            P = cell_p[c]
            sx, sy, sz = corner_sign(a)
            f0 -= w * phi * P * sx
            f1 -= w * phi * P * sy
            f2 -= w * phi * P * sz
            m += 3.0 * w * phi * abs(P)
            sp += phi * P
            sw += phi
        vforce[p, 0] = f0
        vforce[p, 1] = f1
        vforce[p, 2] = f2
        vscale[p] = m
        pvol[p] = sp / sw if sw > 0.0 else 0.0
