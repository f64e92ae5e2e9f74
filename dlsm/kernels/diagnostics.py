"""Diagnostics over the state's arrays: the stiffness bound of the critical time step, the
unbalanced-force ratio, energies and momentum, principal stresses, and the central-spring step
that ``dlsm bench`` compares the DC-DLSM step with. Reductions run serially or per fixed block:
deterministic. Conventions: :mod:`dlsm.kernels`."""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from dlsm.bonds import BOND_ACTIVE
from dlsm.kernels import JIT, bond_vector, cube_modulus, sym_mul
from dlsm.material.duncan_chang import principal_material_kpa_sym as principal_kpa


@numba.njit(parallel=True, **JIT)
def volumetric_stiffness(nbr_ptr, nbr_idx, nbr_bond, ccode, ctab, bw, ainv, volume, kv_p, work,
                         out):
    """out[k] = a bound of row k's absolute sum in the volumetric energy's
    sum_p K_v,p V_p b_p b_p^T (b_p = d eps_v,p / du: w_pq = bw_pq A_p^-1 d_pq at p's
    neighbours q, -sum_q w_pq at p itself), N/m: sum over the centres p that reach k of
    K_v,p V_p |b_pk|_inf |b_p|_1 (Gershgorin). work (N,) scratch: |b_p|_1. Two
    parallel passes, each particle writing its own entry: deterministic."""
    n = nbr_ptr.shape[0] - 1
    dead = ctab.shape[0] - 1
    for p in prange(n):
        s = 0.0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        for k in range(nbr_ptr[p], nbr_ptr[p + 1]):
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
            w0, w1, w2 = sym_mul(ainv, p, d0, d1, d2)
            s += abs(w0) + abs(w1) + abs(w2)
        w0, w1, w2 = sym_mul(ainv, p, c0, c1, c2)
        work[p] = s + abs(w0) + abs(w1) + abs(w2)
    for i in prange(n):
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        r = 0.0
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
            p = nbr_idx[k]
            w0, w1, w2 = sym_mul(ainv, p, d0, d1, d2)
            r += kv_p[p] * volume[p] * work[p] * max(abs(w0), max(abs(w1), abs(w2)))
        w0, w1, w2 = sym_mul(ainv, i, c0, c1, c2)
        out[i] = r + kv_p[i] * volume[i] * work[i] * max(abs(w0), max(abs(w1), abs(w2)))


@numba.njit(parallel=True, **JIT)
def cube_stiffness(pcell, alive, frac, cells, kv_p, h, out):
    """out[k] = row k's absolute sum (Gershgorin) of the cubes' volumetric stiffness
    sum_c phi_c K_c h^3 g_c g_c^T (g_c = d div_c / du, entries s / (4 h)): 24 phi_c K_c h / 16
    per live cube at k (N/m), K_c the mean K_v of the cube's corners, phi_c its solid
    fraction."""
    for k in prange(pcell.shape[0]):
        r = 0.0
        for a in range(8):
            c = pcell[k, a]
            if c < 0 or not alive[c]:
                continue
            r += 1.5 * h * cube_modulus(cells, c, kv_p) * frac[c]
        out[k] = r


@numba.njit(**JIT)
def cube_energy(cells, alive, frac, kv_p, cell_p, h):
    """sum over live cubes with K_c > 0 of phi_c h^3 P_c^2 / (2 K_c) (J), the cubes' volumetric
    energy 1/2 phi_c K_c h^3 div_c^2 for constant K_c."""
    e = 0.0
    for c in range(cells.shape[0]):
        if not alive[c]:
            continue
        K = cube_modulus(cells, c, kv_p)
        if K > 0.0:
            e += 0.5 * frac[c] * h ** 3 * cell_p[c] * cell_p[c] / K
    return e


@numba.njit(parallel=True, **JIT)
def particle_stiffness(nbr_ptr, nbr_bond, bond_state, bond_i, bond_j, kn_p, ks_p, bw, extra,
                       with_extra, out):
    """out[i] = sum over i's active bonds of (k_n + |k_s|) (N/m) [+ extra[i] if with_extra, the
    volumetric term's bound]: the stiffness bound that sets the critical time step
    sqrt(m_i / out[i]). Each particle sums its own bonds in CSR order (no reduction across
    particles: parallel and deterministic)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        s = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            b = nbr_bond[k]
            if bond_state[b] != BOND_ACTIVE:
                continue
            p = bond_i[b]
            q = bond_j[b]
            s += (0.5 * (kn_p[p] + kn_p[q]) + abs(0.5 * (ks_p[p] + ks_p[q]))) * bw[b]
        if with_extra:
            s += extra[i]
        out[i] = s

@numba.njit(parallel=True, **JIT)
def min_mass_stiffness_ratio(nbr_ptr, nbr_idx, nbr_bond, bond_state, kn_p, ks_p, bw, extra,
                             with_extra, m_inert, active, dof_fixed, moving_only):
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
                b = nbr_bond[k]
                if bond_state[b] != BOND_ACTIVE:
                    continue
                j = nbr_idx[k]
                s += (0.5 * (kn_p[i] + kn_p[j]) + abs(0.5 * (ks_p[i] + ks_p[j]))) * bw[b]
            if with_extra:
                s += extra[i]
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

@numba.njit(**JIT)
def unbalanced_sums(nbr_ptr, nbr_bond, bforce, fext, force, dof_fixed, active, vscale,
                    volumetric):
    """(sum over free DOFs of |net force|, sum over active particles of (sum_bonds |f_b|_1 +
    |fext|_1 [+ vscale, the volumetric force terms' 1-norm sum])), N: the unbalanced-force
    ratio's numerator and denominator. Serial, deterministic."""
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
        if volumetric:
            den += vscale[i]
    return num, den

@numba.njit(**JIT)
def kinetic_energy(m, v):
    """sum 1/2 m |v|^2 (J), serial."""
    e = 0.0
    for i in range(m.shape[0]):
        e += 0.5 * m[i] * (v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2])
    return e

@numba.njit(**JIT)
def bond_energy(bond_i, bond_j, bond_state, kn_p, ks_p, bw, bforce):
    """sum over active bonds of F_n^2 / (2 k_n) + |F_s|^2 / (2 k_s) (J): the stored energy of
    Eq. 26 for constant stiffnesses (k_s = 0 bonds contribute their normal part only)."""
    e = 0.0
    for b in range(bond_i.shape[0]):
        if bond_state[b] != BOND_ACTIVE:
            continue
        i = bond_i[b]
        j = bond_j[b]
        kn = 0.5 * (kn_p[i] + kn_p[j]) * bw[b]
        ks = 0.5 * (ks_p[i] + ks_p[j]) * bw[b]
        e += 0.5 * bforce[b, 0] * bforce[b, 0] / kn
        if ks != 0.0:
            e += 0.5 * (bforce[b, 1] ** 2 + bforce[b, 2] ** 2 + bforce[b, 3] ** 2) / ks
    return e


@numba.njit(**JIT)
def volumetric_energy(volume, kv_p, pvol, active):
    """sum over placed particles with K_v > 0 of V' P^2 / (2 K_v) (J), the volumetric energy
    1/2 K_v V' eps_v^2 for constant K_v."""
    e = 0.0
    for i in range(volume.shape[0]):
        if active[i] and kv_p[i] > 0.0:
            e += 0.5 * volume[i] * pvol[i] * pvol[i] / kv_p[i]
    return e

@numba.njit(**JIT)
def momentum(m, v):
    """sum m v (kg m/s), serial."""
    p = np.zeros(3)
    for i in range(m.shape[0]):
        for c in range(3):
            p[c] += m[i] * v[i, c]
    return p

@numba.njit(parallel=True, **JIT)
def principal_stresses_kpa(stress, s1_out, s3_out):
    """Compression-positive principal stresses (kPa) of each particle's stress (Pa, tension +)."""
    for i in prange(stress.shape[0]):
        a, b = principal_kpa(stress[i, 0], stress[i, 1], stress[i, 2], stress[i, 3],
                                          stress[i, 4], stress[i, 5])
        s1_out[i] = a
        s3_out[i] = b


# --------------------------------------------------------------------------------------------
# a plain central-spring step (benchmark baseline; same lattice and data layout)
# --------------------------------------------------------------------------------------------
@numba.njit(parallel=True, **JIT)
def spring_bond_forces(bond_i, bond_j, n0, k, u, fn):
    """fn = k n . (u_j - u_i): linear central springs, total form."""
    for b in prange(bond_i.shape[0]):
        i = bond_i[b]
        j = bond_j[b]
        fn[b] = k[b] * (n0[b, 0] * (u[j, 0] - u[i, 0]) + n0[b, 1] * (u[j, 1] - u[i, 1])
                        + n0[b, 2] * (u[j, 2] - u[i, 2]))

@numba.njit(parallel=True, **JIT)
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
