"""Every numba kernel of the DLSM engine (Eqs. 11-25 of the paper), over flat arrays.

Conventions (mechanics, SI): tension positive, Pa, m, kg, s. Bonds are ``b = (i, j)`` with
``i < j`` and unit vector ``n`` from i to j (initial geometry: the model is geometrically linear,
small strain, like the FEM reference). ``u_n > 0`` is elongation, ``F_n > 0`` is tension; the
force a bond puts on its particle i is ``+(F_n n + F_s)`` and on j ``-(F_n n + F_s)``.

Symmetric tensors are stored as 6 components in the order ``xx, yy, zz, xy, yz, xz``.

Bond states: ``BOND_INACTIVE`` (a particle not placed yet, staged construction), ``BOND_ACTIVE``,
``BOND_BROKEN`` (never heals).

Determinism: every parallel loop writes only its own particle's or bond's entries; particle
force sums are gathered over the CSR neighbour list (no scatter, no atomics), and every reduction
over particles runs serially. Results are therefore bit-identical for any number of threads.
Of ``fastmath`` only ``contract`` is on: a * b + c may become one fused multiply-add, decided
when the kernel is compiled, the same for every thread (the arithmetic stays IEEE: no
reassociation, no approximate division or square root, NaN and inf kept).
"""

from __future__ import annotations


import numba
import numpy as np
from numba import prange

from dlsm.material.duncan_chang import dc_tangent, spring_constants
from dlsm.material.duncan_chang import principal_material_kpa_sym as principal_kpa

BOND_INACTIVE = 0
BOND_ACTIVE = 1
BOND_BROKEN = 2

_OPTS = dict(cache=True, fastmath={"contract"})


@numba.njit(parallel=True, **_OPTS)
def ls_inverse(nbr_ptr, nbr_bond, bgeo, bond_state, ainv):
    """ainv[i] (6 comps) = inverse of A_i = sum_j d_ij d_ij^T over particle i's ACTIVE bonds,
    d_ij = x0_j - x0_i (m). A rank-deficient A (fewer than three independent bonds, e.g. after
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
            L = bgeo[b, 3]
            d0 = L * bgeo[b, 0]
            d1 = L * bgeo[b, 1]
            d2 = L * bgeo[b, 2]
            a00 += d0 * d0
            a11 += d1 * d1
            a22 += d2 * d2
            a01 += d0 * d1
            a12 += d1 * d2
            a02 += d0 * d2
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


# --------------------------------------------------------------------------------------------
# local strain (rate) by least squares, symmetric part (Eqs. 18-19)
# --------------------------------------------------------------------------------------------
# --------------------------------------------------------------------------------------------
# bond forces (Eqs. 11, 14-20) and breakage
# --------------------------------------------------------------------------------------------
@numba.njit(inline="always", **_OPTS)
def _bond_update(b, g, i, j, geo, field, strain, kn_p, ks_p, bforce, scale, incremental):
    """Bond b = (i, j) with geometry row geo[g] = (n, l0) (bgeo with g = b, or a geometry
    table with g = the bond's code)."""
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
    # Eqs. 12, 20: bond stiffness = mean of the two particles' values
    kn = 0.5 * (kn_p[i] + kn_p[j]) * scale
    ks = 0.5 * (ks_p[i] + ks_p[j]) * scale
    if incremental:  # Eqs. 11, 17
        bforce[b, 0] += kn * dn
        bforce[b, 1] += ks * (w0 - wn * nx)
        bforce[b, 2] += ks * (w1 - wn * ny)
        bforce[b, 3] += ks * (w2 - wn * nz)
    else:
        bforce[b, 0] = kn * dn
        bforce[b, 1] = ks * (w0 - wn * nx)
        bforce[b, 2] = ks * (w1 - wn * ny)
        bforce[b, 3] = ks * (w2 - wn * nz)


# --------------------------------------------------------------------------------------------
# per particle: force sum, fabric stress, DC update, integration (Eqs. 2-10 via dc_tangent,
# 12, 20, 21-25)
# --------------------------------------------------------------------------------------------
@numba.njit(inline="always", **_OPTS)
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


# --------------------------------------------------------------------------------------------
# the same gathers over per-CSR-entry geometry (what the explicit solver runs: ~1.5x faster,
# as the entries are read in order instead of bond rows at random)
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **_OPTS)
def csr_geometry(nbr_ptr, nbr_idx, nbr_bond, bgeo, bond_state, cgeo):
    """cgeo[k] = (s n, s l0) for CSR entry k of particle i (s = +1 where i is the bond's i end,
    -1 where it is the j end), or zeros for a bond that is not active (unplaced or broken): the
    gathers then stream through cgeo in CSR order instead of reading bond rows at random, and
    skip dead bonds without reading their state. d_ij = x0_j - x0_i = |s l0| (s n)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            b = nbr_bond[k]
            if bond_state[b] != BOND_ACTIVE:
                for c in range(4):
                    cgeo[k, c] = 0.0
                continue
            sg = 1.0 if nbr_idx[k] > i else -1.0
            for c in range(4):
                cgeo[k, c] = sg * bgeo[b, c]


@numba.njit(inline="always", **_OPTS)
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


@numba.njit(inline="always", **_OPTS)
def _dc_update(i, stress, packed, alpha3d, E_t, nu_t, kn_p, ks_p, dc_flags):
    """Particle i's DC update from its stress (Pa, tension +): compression-positive kPa
    principal stresses, (E_t, nu_t) (Eqs. 2-5, 10), k_n, k_s (Eqs. 12, 20)."""
    sig1, sig3 = principal_kpa(
        stress[i, 0], stress[i, 1], stress[i, 2], stress[i, 3], stress[i, 4],
        stress[i, 5])
    e_kpa, nu, fl = dc_tangent(sig1, sig3, packed)
    e_pa = e_kpa * 1000.0
    kn, ks = spring_constants(e_pa, nu, alpha3d)
    E_t[i] = e_pa
    nu_t[i] = nu
    kn_p[i] = kn
    ks_p[i] = ks
    dc_flags[i] = fl


@numba.njit(**_OPTS)
def geometry_table(bgeo_bits, max_rows, btab_bits, bcode):
    """Distinct rows of bgeo (compared bit for bit, as uint64 views) into btab_bits[:T] and
    bcode[b] = the row of bond b; returns T, or -1 if there are more than max_rows."""
    nb = bgeo_bits.shape[0]
    t_n = 0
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


@numba.njit(parallel=True, **_OPTS)
def csr_codes(nbr_ptr, nbr_idx, nbr_bond, bcode, n_rows, ccode):
    """ccode[k] = bcode[b] for CSR entry k of particle i at the bond's i end, bcode[b] + n_rows
    at its j end: rows of the signed table (btab; -btab), i.e. cgeo's (s n, s l0)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            c = bcode[nbr_bond[k]]
            ccode[k] = c if nbr_idx[k] > i else c + n_rows


@numba.njit(parallel=True, **_OPTS)
def csr_live_codes(nbr_bond, bond_state, ccode, dead, out):
    """out[k] = ccode[k] where entry k's bond is active, else ``dead`` (the geometry table's
    last row, zeros): the per-particle gathers then skip dead entries without reading
    bond_state."""
    for k in prange(ccode.shape[0]):
        out[k] = ccode[k] if bond_state[nbr_bond[k]] == BOND_ACTIVE else dead


@numba.njit(parallel=True, **_OPTS)
def local_strain(nbr_ptr, nbr_idx, ccode, ctab, field, ainv, out):
    """Least-squares local strain (rate), with the entry geometry ctab[ccode[k]] = (s n, s l0)
    (State.entry_geometry: the live codes, where an entry whose bond is not active has the
    table's last row, all zeros, and is skipped) (Eqs. 18-19):
    out[i] = sym(G_i), G_i = argmin sum_j |(f_j - f_i) - G d_ij|^2 = (sum (f_j-f_i) d^T) A_i^-1.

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
            L = abs(ctab[g, 3])
            j = nbr_idx[k]
            d0 = L * ctab[g, 0]
            d1 = L * ctab[g, 1]
            d2 = L * ctab[g, 2]
            g0 = field[j, 0] - f0
            g1 = field[j, 1] - f1
            g2 = field[j, 2] - f2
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


@numba.njit(inline="always", **_OPTS)
def _coded_bond(b, i, j, bcode, btab, bond_state, field, strain, kn_p, ks_p, bforce, scale,
                incremental, fracture, u, un_ref, un_star, just_broken):
    """Bond b = (i, j)'s update as :func:`bond_forces` (Eqs. 11, 14-20; breakage check first if
    fracture) with its geometry btab[bcode[b]] = (n, l0). Returns 1 if it broke, else 0."""
    g = bcode[b]
    if fracture:
        un = (btab[g, 0] * (u[j, 0] - u[i, 0]) + btab[g, 1] * (u[j, 1] - u[i, 1])
              + btab[g, 2] * (u[j, 2] - u[i, 2]) - un_ref[b])
        if un >= un_star[b]:  # Eq. 11: the spring holds only while u_n < u_n*
            bond_state[b] = BOND_BROKEN
            just_broken[b] = 1
            for c in range(4):
                bforce[b, c] = 0.0
            return 1
    _bond_update(b, g, i, j, btab, field, strain, kn_p, ks_p, bforce, scale, incremental)
    return 0


@numba.njit(inline="always", **_OPTS)
def _coded_particle(i, nbr_ptr, nbr_bond, ccode, ctab, bforce, fext, volume, active,
                    dof_fixed, v_presc, m_inert, chi, dt, v, u, force, stress, surface,
                    do_stress, do_dc, do_integrate, packed, alpha3d, E_t, nu_t, kn_p, ks_p,
                    dc_flags):
    """Particle i's part of the particle update (force sum, Eq. 24 stress, DC update,
    Eqs. 21-23) with the live entry geometry ctab[ccode[k]] = (s n, s l0); entries with the
    table's last row (bonds that are not active) are skipped."""
    dead = ctab.shape[0] - 1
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
            lam = ctab[g, 3]
            F = bforce[b, 0]
            if lam >= 0.0:
                g0 = F * nx + bforce[b, 1]
                g1 = F * ny + bforce[b, 2]
                g2 = F * nz + bforce[b, 3]
            else:
                g0 = F * nx - bforce[b, 1]
                g1 = F * ny - bforce[b, 2]
                g2 = F * nz - bforce[b, 3]
            f0 += g0
            f1 += g1
            f2 += g2
            L = abs(lam)  # Eq. 24
            g0 *= L
            g1 *= L
            g2 *= L
            s00 += g0 * nx
            s11 += g1 * ny
            s22 += g2 * nz
            s01 += g0 * ny + g1 * nx
            s12 += g1 * nz + g2 * ny
            s02 += g0 * nz + g2 * nx
        force[i, 0] = f0
        force[i, 1] = f1
        force[i, 2] = f2
        c = 0.5 / volume[i]
        stress[i, 0] = c * s00 + surface[i, 0]
        stress[i, 1] = c * s11 + surface[i, 1]
        stress[i, 2] = c * s22 + surface[i, 2]
        stress[i, 3] = 0.5 * c * s01 + surface[i, 3]
        stress[i, 4] = 0.5 * c * s12 + surface[i, 4]
        stress[i, 5] = 0.5 * c * s02 + surface[i, 5]
        if active[i] and do_dc:
            _dc_update(i, stress, packed, alpha3d, E_t, nu_t, kn_p, ks_p, dc_flags)
    else:
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            g = ccode[k]
            if g == dead:
                continue
            b = nbr_bond[k]
            F = bforce[b, 0]
            if ctab[g, 3] >= 0.0:
                f0 += F * ctab[g, 0] + bforce[b, 1]
                f1 += F * ctab[g, 1] + bforce[b, 2]
                f2 += F * ctab[g, 2] + bforce[b, 3]
            else:
                f0 += F * ctab[g, 0] - bforce[b, 1]
                f1 += F * ctab[g, 1] - bforce[b, 2]
                f2 += F * ctab[g, 2] - bforce[b, 3]
        force[i, 0] = f0
        force[i, 1] = f1
        force[i, 2] = f2
    if do_integrate and active[i]:
        _integrate(i, f0, f1, f2, dof_fixed, v_presc, m_inert, chi, dt, v, u)


@numba.njit(parallel=True, **_OPTS)
def bond_forces(bond_i, bond_j, bcode, btab, bond_state, field, strain, kn_p, ks_p, bforce,
                scale, incremental, fracture, u, un_ref, un_star, just_broken):
    """Update the normal force F_n (N, tension positive) and shear force vector F_s (N) of every
    active bond (bforce rows), with the bond geometry btab[bcode[b]] = (n, l0)
    (State.geometry_codes). Returns the number of bonds that broke in this call.

    incremental (Eqs. 11, 17): F_n += k_n (n . (v_j - v_i)) dt, F_s += k_s l (P_n eps_dot_b n) dt
        with field = velocities, strain = local strain rates, scale = dt.
    total: F_n = k_n n . (u_j - u_i), F_s = k_s l P_n eps_b n with field = displacements,
        strain = local strains, scale = 1 (the linear-elastic check of the incremental form).
    k_n, k_s of the bond: mean of its two particles' values (Eqs. 12, 20); eps_b = mean of the two
    particles' local strains (Eq. 19); P_n = I - n n^T removes the normal part (Eq. 18).
    fracture: before the update, a bond whose normal deformation u_n = n . (u_j - u_i) - un_ref
    (Eq. 14, small-strain form, counted from the bond's placement) reaches un_star (m) breaks:
    normal and shear spring together, forces set to zero, state BOND_BROKEN for good."""
    nbroken = 0
    for b in prange(bond_i.shape[0]):
        if bond_state[b] != BOND_ACTIVE:
            continue
        nbroken += _coded_bond(b, bond_i[b], bond_j[b], bcode, btab, bond_state, field, strain,
                               kn_p, ks_p, bforce, scale, incremental, fracture, u, un_ref,
                               un_star, just_broken)
    return nbroken


@numba.njit(parallel=True, **_OPTS)
def particle_update(nbr_ptr, nbr_bond, ccode, ctab, bforce, fext, volume,
                    active, dof_fixed, v_presc, m_inert, chi, dt, v, u, force, stress,
                    surface, do_stress, do_dc, do_integrate, packed, alpha3d, E_t, nu_t,
                    kn_p, ks_p, dc_flags):
    """Per particle, with the live entry geometry ctab[ccode[k]] = (s n, s l0)
    (State.entry_geometry; bonds that are not active are skipped). For each particle i
    (independent of the others, so race-free):

    force[i] = fext[i] + sum over its bonds of (+-)(F_n n + F_s)   (gathered, N)
    do_stress: stress[i] = 1/(2 V_i') sum l0 sym((F_n n + F_s) (x) n)   (Eq. 24, Pa, tension +)
        + surface[i], the share of the bonds a surface particle lacks (surface_stress_update)
    do_dc: (sigma1, sigma3) = compression-positive kPa principal stresses
        (:func:`principal_kpa`), (E_t, nu_t) = dc_tangent
        (Eqs. 2-5, 10), kn_p, ks_p = spring_constants(E_t, nu_t, alpha3d) (Eqs. 12, 20);
        dc_flags[i] = that call's cap flags.
    do_integrate: v += (F - chi |F| sgn(v)) dt / m (Eqs. 21, 23, per component; chi = 0 gives
        Eq. 21), or v = v_presc on restrained components; u += v dt (Eq. 22). Inactive
        particles (not placed yet) stay at rest."""
    for i in prange(nbr_ptr.shape[0] - 1):
        _coded_particle(i, nbr_ptr, nbr_bond, ccode, ctab, bforce, fext, volume,
                        active, dof_fixed, v_presc, m_inert, chi, dt, v, u, force, stress,
                        surface, do_stress, do_dc, do_integrate, packed, alpha3d, E_t, nu_t,
                        kn_p, ks_p, dc_flags)


@numba.njit(parallel=True, **_OPTS)
def min_mass_stiffness_ratio(nbr_ptr, nbr_idx, nbr_bond, bond_state, kn_p, ks_p, m_inert,
                             active, dof_fixed, moving_only):
    """min over placed particles with K_i > 0 (and, if moving_only, at least one free
    component) of m_inert_i / K_i (kg m/N = s^2), K_i as :func:`particle_stiffness` (same
    sums in the same order); inf if there is none. The critical step is its square root.
    Each particle's ratio is its own; the minimum (exact, order-free) is taken per block of
    4096 particles in parallel and over the blocks serially: deterministic."""
    n = nbr_ptr.shape[0] - 1
    blk = 4096
    nblk = (n + blk - 1) // blk
    mins = np.full(nblk, np.inf)
    for q in prange(nblk):
        r = np.inf
        for i in range(q * blk, min(n, (q + 1) * blk)):
            if not active[i]:
                continue
            if moving_only and dof_fixed[i, 0] and dof_fixed[i, 1] and dof_fixed[i, 2]:
                continue
            s = 0.0
            for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
                if bond_state[nbr_bond[k]] != BOND_ACTIVE:
                    continue
                j = nbr_idx[k]
                s += 0.5 * (kn_p[i] + kn_p[j]) + abs(0.5 * (ks_p[i] + ks_p[j]))
            if s > 0.0:
                x = m_inert[i] / s
                if x < r:
                    r = x
        mins[q] = r
    r = np.inf
    for q in range(nblk):
        if mins[q] < r:
            r = mins[q]
    return r


# --------------------------------------------------------------------------------------------
# surface particles: the share of Eq. 24 of the bonds they lack
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **_OPTS)
def surface_stress_update(sidx, s_normal, s_shear, active, kn_p, ks_p, strain, scale,
                          incremental, surface):
    """surface[i] (+)= (k_n,i A_i + k_s,i B_i) strain[i] scale for the surface particles sidx.

    A particle on the solid's surface lacks some bonds of the lattice's stencil, so Eq. 24 over
    its own bonds undercounts its stress (by ~10-25 % for in-plane components) and shows a
    spurious normal stress. Each missing bond is given the force it would carry under the
    particle's own least-squares strain, f = k_n l (n.eps n) n + k_s l (eps n - (n.eps n) n)
    (Eqs. 12, 18, 20 with eps_bond = eps_i), and its Eq. 24 share l sym(f (x) n)/(2 V') is added:
    A_i, B_i (6x6, Voigt xx yy zz xy yz xz, tensor shear components) are these shares per unit
    k_n and k_s. Uniform strain then gives the bulk stress at every surface particle. Forces
    are unchanged: this is the stress measurement only (and what the DC update reads).
    incremental: strain = strain rate, scale = dt, accumulated; else strain = total strain."""
    for a in prange(sidx.shape[0]):
        i = sidx[a]
        if not active[i]:
            continue
        kn = kn_p[i] * scale
        ks = ks_p[i] * scale
        for r in range(6):
            acc = 0.0
            for c in range(6):
                acc += (kn * s_normal[a, r, c] + ks * s_shear[a, r, c]) * strain[i, c]
            if incremental:
                surface[i, r] += acc
            else:
                surface[i, r] = acc


# --------------------------------------------------------------------------------------------
# a plain central-spring step (benchmark baseline; same lattice and data layout)
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **_OPTS)
def spring_bond_forces(bond_i, bond_j, n0, k, u, fn):
    """fn = k n . (u_j - u_i): linear central springs, total form."""
    for b in prange(bond_i.shape[0]):
        i = bond_i[b]
        j = bond_j[b]
        fn[b] = k[b] * (n0[b, 0] * (u[j, 0] - u[i, 0]) + n0[b, 1] * (u[j, 1] - u[i, 1])
                        + n0[b, 2] * (u[j, 2] - u[i, 2]))


@numba.njit(parallel=True, **_OPTS)
def spring_particle_update(nbr_ptr, nbr_idx, nbr_bond, n0, fn, m, dt, v, u):
    """Gather central-spring forces and integrate (Eqs. 21-22, undamped)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            b = nbr_bond[k]
            F = fn[b] if nbr_idx[k] > i else -fn[b]
            f0 += F * n0[b, 0]
            f1 += F * n0[b, 1]
            f2 += F * n0[b, 2]
        s = dt / m[i]
        v[i, 0] += f0 * s
        v[i, 1] += f1 * s
        v[i, 2] += f2 * s
        u[i, 0] += v[i, 0] * dt
        u[i, 1] += v[i, 1] * dt
        u[i, 2] += v[i, 2] * dt


# --------------------------------------------------------------------------------------------
# diagnostics (serial reductions: deterministic)
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **_OPTS)
def particle_stiffness(nbr_ptr, nbr_bond, bond_state, bond_i, bond_j, kn_p, ks_p, out):
    """out[i] = sum over i's active bonds of (k_n + |k_s|) (N/m): the stiffness bound that sets the
    critical time step sqrt(m_i / out[i]). Each particle sums its own bonds in CSR order (no
    reduction across particles: parallel and deterministic)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        s = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            b = nbr_bond[k]
            if bond_state[b] != BOND_ACTIVE:
                continue
            p = bond_i[b]
            q = bond_j[b]
            s += 0.5 * (kn_p[p] + kn_p[q]) + abs(0.5 * (ks_p[p] + ks_p[q]))
        out[i] = s


@numba.njit(**_OPTS)
def unbalanced_ratio(nbr_ptr, nbr_bond, bforce, fext, force, dof_fixed, active):
    """sum over free DOFs of |net force| / sum over active particles of (sum_bonds |f_b|_1 +
    |fext|_1): 0 at static equilibrium, O(1) far from it. Serial, deterministic."""
    num = 0.0
    den = 0.0
    n = nbr_ptr.shape[0] - 1
    for i in range(n):
        if not active[i]:
            continue
        for c in range(3):
            if not dof_fixed[i, c]:
                num += abs(force[i, c])
            den += abs(fext[i, c])
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            b = nbr_bond[k]
            den += abs(bforce[b, 0]) + abs(bforce[b, 1]) + abs(bforce[b, 2]) + abs(bforce[b, 3])
    if den == 0.0:
        return 0.0 if num == 0.0 else np.inf
    return num / den


@numba.njit(**_OPTS)
def kinetic_energy(m, v):
    """sum 1/2 m |v|^2 (J), serial."""
    e = 0.0
    for i in range(m.shape[0]):
        e += 0.5 * m[i] * (v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
    return e


@numba.njit(**_OPTS)
def bond_energy(bond_i, bond_j, bond_state, kn_p, ks_p, bforce):
    """sum over active bonds of F_n^2 / (2 k_n) + |F_s|^2 / (2 k_s) (J): the stored energy of
    Eq. 26 for constant stiffnesses (k_s = 0 bonds contribute their normal part only)."""
    e = 0.0
    for b in range(bond_i.shape[0]):
        if bond_state[b] != BOND_ACTIVE:
            continue
        i = bond_i[b]
        j = bond_j[b]
        kn = 0.5 * (kn_p[i] + kn_p[j])
        ks = 0.5 * (ks_p[i] + ks_p[j])
        e += 0.5 * bforce[b, 0] * bforce[b, 0] / kn
        if ks != 0.0:
            e += 0.5 * (bforce[b, 1] ** 2 + bforce[b, 2] ** 2 + bforce[b, 3] ** 2) / ks
    return e


@numba.njit(**_OPTS)
def momentum(m, v):
    """sum m v (kg m/s), serial."""
    p = np.zeros(3)
    for i in range(m.shape[0]):
        for c in range(3):
            p[c] += m[i] * v[i, c]
    return p


@numba.njit(parallel=True, **_OPTS)
def principal_stresses_kpa(stress, s1_out, s3_out):
    """Compression-positive principal stresses (kPa) of each particle's stress (Pa, tension +)."""
    for i in prange(stress.shape[0]):
        a, b = principal_kpa(stress[i, 0], stress[i, 1], stress[i, 2], stress[i, 3],
                                          stress[i, 4], stress[i, 5])
        s1_out[i] = a
        s3_out[i] = b


# ============================================================================================
# implicit solver: the lattice stiffness K (f_int = -K u) assembled directly in CSR
# (dlsm.solvers.implicit). K's sparsity is particle to particle within two bond hops (the
# shear term couples a bond to its particles' least-squares clusters). Each row block is
# computed by its own particle from the CSR neighbour lists in a fixed order (no scatter):
# deterministic for any thread count.
# ============================================================================================
@numba.njit(**_OPTS)
def _two_hop(i, nbr_ptr, nbr_idx, cgeo):
    """Sorted unique particles within two active-bond hops of particle i (i included)."""
    m = 1
    for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
        if cgeo[k, 3] == 0.0:
            continue
        j = nbr_idx[k]
        m += 1 + (nbr_ptr[j + 1] - nbr_ptr[j])
    cand = np.empty(m, dtype=np.int64)
    cand[0] = i
    m = 1
    for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
        if cgeo[k, 3] == 0.0:
            continue
        j = nbr_idx[k]
        cand[m] = j
        m += 1
        for k2 in range(nbr_ptr[j], nbr_ptr[j + 1]):
            if cgeo[k2, 3] == 0.0:
                continue
            cand[m] = nbr_idx[k2]
            m += 1
    cand = np.sort(cand[:m])
    u = 0
    for t in range(m):
        if t == 0 or cand[t] != cand[t - 1]:
            cand[u] = cand[t]
            u += 1
    return cand[:u]


@numba.njit(parallel=True, **_OPTS)
def stiffness_pattern(nbr_ptr, nbr_idx, cgeo):
    """Block (3x3) CSR pattern of K over particles: (ptr (N+1,), cols (nnzb,)), row i holding
    the sorted particles within two active-bond hops of i, i itself always included (so every
    row has its diagonal block). Active bonds: cgeo[k, 3] != 0 (kernels.csr_geometry)."""
    n = nbr_ptr.shape[0] - 1
    cnt = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        cnt[i] = _two_hop(i, nbr_ptr, nbr_idx, cgeo).shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + cnt[i]
    cols = np.empty(ptr[n], dtype=np.int64)
    for i in prange(n):
        row = _two_hop(i, nbr_ptr, nbr_idx, cgeo)
        for t in range(row.shape[0]):
            cols[ptr[i] + t] = row[t]
    return ptr, cols


@numba.njit(parallel=True, **_OPTS)
def stiffness_scalar_pattern(ptr, cols, sptr, sidx):
    """Scalar CSR pattern (3N x 3N) of a block pattern: row 3i+a holds, for each block column
    r of row i in order, the columns 3r, 3r+1, 3r+2. sptr (3N+1,), sidx (9 nnzb,) are filled
    (any integer dtype, e.g. PETSc's)."""
    n = ptr.shape[0] - 1
    for i in prange(n):
        cnt = ptr[i + 1] - ptr[i]
        for a in range(3):
            s = 9 * ptr[i] + 3 * a * cnt
            sptr[3 * i + a] = s
            for t in range(cnt):
                r = cols[ptr[i] + t]
                for c in range(3):
                    sidx[s + 3 * t + c] = 3 * r + c
    sptr[3 * n] = 9 * ptr[n]


@numba.njit(inline="always", **_OPTS)
def _block_pos(cols, lo, hi, r):
    """Index of particle r in the sorted cols[lo:hi] (binary search; r is there)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if cols[mid] < r:
            lo = mid + 1
        else:
            hi = mid
    return lo


@numba.njit(inline="always", **_OPTS)
def _eliminate_fixed(i, vals, base, cnt, lo, pi, cols, fixed, unit):
    """Eliminate the restrained dofs from particle i's block row (cnt blocks from vals[base],
    its diagonal block at position pi): a fixed row becomes unit times the identity, a fixed
    column zero (the solve's K for the free dofs, prescribed values moved to the right side)."""
    for a in range(3):
        rs = base + 3 * a * cnt
        if fixed[i, a]:
            for t in range(3 * cnt):
                vals[rs + t] = 0.0
            vals[rs + 3 * pi + a] = unit
            continue
        for t in range(cnt):
            r = cols[lo + t]
            for b in range(3):
                if fixed[r, b]:
                    vals[rs + 3 * t + b] = 0.0


@numba.njit(parallel=True, **_OPTS)
def stiffness_values(nbr_ptr, nbr_idx, cgeo, ainv, kn_p, ks_p, ptr, cols, fixed, unit, vals):
    """Values of K (N/m) in the scalar CSR layout of stiffness_scalar_pattern: f_int = -K u is
    the total-form force of bond_forces + particle_update (Eqs. 11-20) for displacements u.

    Per bond of particle i (other end c, m = s n its unit vector seen from i, l0, k_n, k_s the
    means of the two particles' constants, Eqs. 12, 20):
      normal (Eq. 11):  f_i += k_n m m^T (u_c - u_i);
      shear (Eqs. 17-19): f_i += (k_s l0 / 2) P (eps_i + eps_c) m, P = I - m m^T, where
        eps_p m = sum_q M_pq (u_q - u_p), M_pq = ((w.m) I + w m^T) / 2, w = A_p^-1 d_pq over p's
        active bonds (d_pq = x0_q - x0_p; ainv as kernels.ls_inverse, zero for a rank-deficient
        cluster).
    fixed (N,3) bool: restrained dofs are eliminated, their rows become ``unit`` on the
    diagonal and zeros elsewhere, their columns zeros in the other rows (the caller moves the
    prescribed values to the right-hand side). All False gives K itself."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        lo = ptr[i]
        hi = ptr[i + 1]
        cnt = hi - lo
        base = 9 * lo
        for t in range(9 * cnt):
            vals[base + t] = 0.0
        pi = _block_pos(cols, lo, hi, i) - lo
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            lam = cgeo[k, 3]
            if lam == 0.0:
                continue
            c = np.int64(nbr_idx[k])
            L = abs(lam)
            m0 = cgeo[k, 0]
            m1 = cgeo[k, 1]
            m2 = cgeo[k, 2]
            kn = 0.5 * (kn_p[i] + kn_p[c])
            h = 0.25 * (ks_p[i] + ks_p[c]) * L  # k_s l0 / 2
            pc = _block_pos(cols, lo, hi, c) - lo
            for a in range(3):
                ma = m0 if a == 0 else (m1 if a == 1 else m2)
                for b in range(3):
                    mb = m0 if b == 0 else (m1 if b == 1 else m2)
                    v = kn * ma * mb
                    vals[base + 3 * a * cnt + 3 * pi + b] += v
                    vals[base + 3 * a * cnt + 3 * pc + b] -= v
            for e in range(2):
                p = np.int64(i) if e == 0 else c
                b00 = ainv[p, 0]
                b11 = ainv[p, 1]
                b22 = ainv[p, 2]
                b01 = ainv[p, 3]
                b12 = ainv[p, 4]
                b02 = ainv[p, 5]
                pp = _block_pos(cols, lo, hi, p) - lo
                for k2 in range(nbr_ptr[p], nbr_ptr[p + 1]):
                    L2 = abs(cgeo[k2, 3])
                    if L2 == 0.0:
                        continue
                    q = nbr_idx[k2]
                    d0 = L2 * cgeo[k2, 0]
                    d1 = L2 * cgeo[k2, 1]
                    d2 = L2 * cgeo[k2, 2]
                    w0 = b00 * d0 + b01 * d1 + b02 * d2
                    w1 = b01 * d0 + b11 * d1 + b12 * d2
                    w2 = b02 * d0 + b12 * d1 + b22 * d2
                    wm = w0 * m0 + w1 * m1 + w2 * m2
                    pq = _block_pos(cols, lo, hi, q) - lo
                    # C = h P M_pq = (h/2) ((w.m) (I - 2 m m^T) + w m^T); K_iq -= C, K_ip += C
                    for a in range(3):
                        ma = m0 if a == 0 else (m1 if a == 1 else m2)
                        wa = w0 if a == 0 else (w1 if a == 1 else w2)
                        for b in range(3):
                            mb = m0 if b == 0 else (m1 if b == 1 else m2)
                            cab = wa * mb - 2.0 * wm * ma * mb
                            if a == b:
                                cab += wm
                            cab *= 0.5 * h
                            vals[base + 3 * a * cnt + 3 * pq + b] -= cab
                            vals[base + 3 * a * cnt + 3 * pp + b] += cab
        _eliminate_fixed(i, vals, base, cnt, lo, pi, cols, fixed, unit)


@numba.njit(parallel=True, **_OPTS)
def csr_keep_mask(sptr, vals, drop, mask, counts):
    """mask[t] |= |vals[t]| > drop * max |row r| for every entry t of CSR row r (the rest:
    cancellation residue, see dlsm.solvers.implicit.DROP_BELOW); counts[r] = the row's kept
    entries. Returns the number of entries newly kept."""
    n = sptr.shape[0] - 1
    added = 0
    for r in prange(n):
        mx = 0.0
        for t in range(sptr[r], sptr[r + 1]):
            mx = max(mx, abs(vals[t]))
        thr = drop * mx
        c = 0
        a = 0
        for t in range(sptr[r], sptr[r + 1]):
            if not mask[t] and abs(vals[t]) > thr:
                mask[t] = True
                a += 1
            if mask[t]:
                c += 1
        counts[r] = c
        added += a
    return added


@numba.njit(parallel=True, **_OPTS)
def csr_keep_fill(sptr, sidx, vals, mask, indptr, out_idx, out_vals):
    """The kept entries (csr_keep_mask) of each row, in order, at indptr[r]."""
    n = sptr.shape[0] - 1
    for r in prange(n):
        o = indptr[r]
        for t in range(sptr[r], sptr[r + 1]):
            if mask[t]:
                out_idx[o] = sidx[t]
                out_vals[o] = vals[t]
                o += 1


# ============================================================================================
# The matrix-free implicit solve's preconditioner matrix (dlsm.solvers.implicit): the lattice's
# springs as two-particle springs on one bond hop (block CSR, 3x3 blocks, symmetric), a cheap
# stand-in for K whose two-hop shear pattern is too large to assemble on big lattices.
# ============================================================================================
@numba.njit(parallel=True, **_OPTS)
def spring_stiffness_pattern(nbr_ptr, nbr_idx, cgeo):
    """Block CSR pattern (ptr (N+1,), cols (nnzb,)): row i holds the sorted particles {i} and
    its active-bond neighbours (cgeo[k, 3] != 0), the one-hop stencil."""
    n = nbr_ptr.shape[0] - 1
    cnt = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        c = 1
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if cgeo[k, 3] != 0.0:
                c += 1
        cnt[i] = c
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + cnt[i]
    cols = np.empty(ptr[n], dtype=np.int64)
    for i in prange(n):
        lo = ptr[i]
        t = lo
        cols[t] = i
        t += 1
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if cgeo[k, 3] != 0.0:
                cols[t] = nbr_idx[k]
                t += 1
        cols[lo:ptr[i + 1]] = np.sort(cols[lo:ptr[i + 1]])
    return ptr, cols


@numba.njit(parallel=True, **_OPTS)
def spring_stiffness_values(nbr_ptr, nbr_idx, cgeo, kn_p, ks_p, shear, ptr, cols, fixed, unit,
                            vals):
    """Values (N/m, scalar CSR layout of stiffness_scalar_pattern over spring_stiffness_pattern)
    of the symmetric two-particle spring matrix: per active bond (i, c), m its unit vector,
    k_n, k_s the means of the two particles' constants (Eqs. 12, 20),
        S = k_n m m^T + shear k_s (I - m m^T),   S_ii += S,  S_ic -= S
    (shear = 0: the normal springs of Eq. 11 alone; shear = 1: the shear term of Eqs. 17-19
    for an affine displacement, k_s P (u_c - u_i), as a two-particle spring). ``fixed``,
    ``unit``: eliminated dofs as in stiffness_values."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        lo = ptr[i]
        hi = ptr[i + 1]
        cnt = hi - lo
        base = 9 * lo
        for t in range(9 * cnt):
            vals[base + t] = 0.0
        pi = _block_pos(cols, lo, hi, i) - lo
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if cgeo[k, 3] == 0.0:
                continue
            c = np.int64(nbr_idx[k])
            m0 = cgeo[k, 0]
            m1 = cgeo[k, 1]
            m2 = cgeo[k, 2]
            kn = 0.5 * (kn_p[i] + kn_p[c])
            ks = 0.5 * (ks_p[i] + ks_p[c]) * shear
            pc = _block_pos(cols, lo, hi, c) - lo
            for a in range(3):
                ma = m0 if a == 0 else (m1 if a == 1 else m2)
                for b in range(3):
                    mb = m0 if b == 0 else (m1 if b == 1 else m2)
                    v = (kn - ks) * ma * mb
                    if a == b:
                        v += ks
                    vals[base + 3 * a * cnt + 3 * pi + b] += v
                    vals[base + 3 * a * cnt + 3 * pc + b] -= v
        _eliminate_fixed(i, vals, base, cnt, lo, pi, cols, fixed, unit)
