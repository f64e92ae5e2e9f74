"""The implicit solver's matrices, assembled directly in CSR (:mod:`dlsm.solvers.implicit`).

The lattice stiffness K (f_int = -K u): its sparsity is particle to particle within two bond
hops (the shear term couples a bond to its particles' least-squares clusters). Each row block
is computed by its own particle from the CSR neighbour lists in a fixed order (no scatter):
deterministic for any thread count. The matrix-free path's preconditioner matrix: the
lattice's springs as two-particle springs on one bond hop (block CSR, 3x3 blocks, symmetric),
a cheap stand-in for K. Bond geometry per CSR entry k: ctab[ccode[k]] = (s n, s l0), an
entry whose bond is not active on ctab's zero row (State.entry_geometry). Conventions:
:mod:`dlsm.kernels`.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from dlsm.kernels import JIT, bond_vector, corner_sign, cube_modulus, sym_mul


@numba.njit(inline="always", **JIT)
def _sorted_unique(cand):
    """The sorted distinct values of cand (sorted in place; a view of its start)."""
    cand.sort()
    u = 0
    for t in range(cand.shape[0]):
        if t == 0 or cand[t] != cand[u - 1]:
            cand[u] = cand[t]
            u += 1
    return cand[:u]


@numba.njit(**JIT)
def two_hop(i, nbr_ptr, nbr_idx, ccode, ctab):
    """Sorted unique particles within two active-bond hops of particle i (i included)."""
    m = 1
    for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
        if ctab[ccode[k], 3] == 0.0:
            continue
        j = nbr_idx[k]
        m += 1 + (nbr_ptr[j + 1] - nbr_ptr[j])
    cand = np.empty(m, dtype=np.int64)
    cand[0] = i
    m = 1
    for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
        if ctab[ccode[k], 3] == 0.0:
            continue
        j = nbr_idx[k]
        cand[m] = j
        m += 1
        for k2 in range(nbr_ptr[j], nbr_ptr[j + 1]):
            if ctab[ccode[k2], 3] == 0.0:
                continue
            cand[m] = nbr_idx[k2]
            m += 1
    return _sorted_unique(cand[:m])


@numba.njit(parallel=True, **JIT)
def stiffness_pattern(nbr_ptr, nbr_idx, ccode, ctab):
    """Block (3x3) CSR pattern of K over particles: (ptr (N+1,), cols (nnzb,)), row i holding
    the sorted particles within two active-bond hops of i, i itself always included (so every
    row has its diagonal block). Active bonds: ctab[ccode[k], 3] != 0 (State.entry_geometry)."""
    n = nbr_ptr.shape[0] - 1
    cnt = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        cnt[i] = two_hop(i, nbr_ptr, nbr_idx, ccode, ctab).shape[0]
    ptr = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        ptr[i + 1] = ptr[i] + cnt[i]
    cols = np.empty(ptr[n], dtype=np.int64)
    for i in prange(n):
        row = two_hop(i, nbr_ptr, nbr_idx, ccode, ctab)
        for t in range(row.shape[0]):
            cols[ptr[i] + t] = row[t]
    return ptr, cols

@numba.njit(parallel=True, **JIT)
def scalar_row_starts(ptr, sptr):
    """The scalar CSR row starts (3N x 3N) of a block pattern: row 3i+a holds, for each block
    column r of row i in order, the columns 3r, 3r+1, 3r+2; sptr (3N+1,) is filled (any
    integer dtype, e.g. PETSc's)."""
    n = ptr.shape[0] - 1
    for i in prange(n):
        cnt = ptr[i + 1] - ptr[i]
        for a in range(3):
            sptr[3 * i + a] = 9 * ptr[i] + 3 * a * cnt
    sptr[3 * n] = 9 * ptr[n]

@numba.njit(parallel=True, **JIT)
def scalar_columns(ptr, cols, sidx):
    """The scalar CSR columns of a block pattern (laid out as scalar_row_starts): sidx (9 nnzb,)."""
    n = ptr.shape[0] - 1
    for i in prange(n):
        cnt = ptr[i + 1] - ptr[i]
        for a in range(3):
            s = 9 * ptr[i] + 3 * a * cnt
            for t in range(cnt):
                r = cols[ptr[i] + t]
                for c in range(3):
                    sidx[s + 3 * t + c] = 3 * r + c

@numba.njit(inline="always", **JIT)
def _block_pos(cols, lo, hi, r):
    """Index of particle r in the sorted cols[lo:hi] (binary search; r is there)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if cols[mid] < r:
            lo = mid + 1
        else:
            hi = mid
    return lo

@numba.njit(inline="always", **JIT)
def _find_block(cols, lo, hi, r):
    """Index of particle r in the sorted cols[lo:hi] counted from lo, or -1 if it is absent."""
    a = lo
    b = hi
    while a < b:
        mid = (a + b) // 2
        if cols[mid] < r:
            a = mid + 1
        else:
            b = mid
    return a - lo if a < hi and cols[a] == r else -1


@numba.njit(inline="always", **JIT)
def _volumetric_rows(i, nbr_ptr, nbr_idx, nbr_bond, bw, ccode, ctab, ainv, volume, kv_p, cols, lo, hi,
                     base, vals):
    """Add particle i's block row of the volumetric energy's stiffness
    K_v = sum_p c_p b_p b_p^T (c_p = K_v,p V_p; b_p = d eps_v,p / du: w_pq = bw_pq A_p^-1 d_pq at
    p's neighbours q, -sum_q w_pq at p) to vals: row i gets c_p b_pi b_pq^T for the centres p in
    {i} and i's neighbours (the two-hop pattern holds every block)."""
    cnt = hi - lo
    # centre index t = -1: i itself; else i's CSR entry t
    for t in range(nbr_ptr[i] - 1, nbr_ptr[i + 1]):
        if t < nbr_ptr[i]:
            p = np.int64(i)
        else:
            if ctab[ccode[t], 3] == 0.0:
                continue
            p = np.int64(nbr_idx[t])
        cp = kv_p[p] * volume[p]
        if cp == 0.0:
            continue
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        for k2 in range(nbr_ptr[p], nbr_ptr[p + 1]):
            if ctab[ccode[k2], 3] == 0.0:
                continue
            d0, d1, d2 = bond_vector(ctab, ccode[k2])
            wk = bw[nbr_bond[k2]]
            c0 += wk * d0
            c1 += wk * d1
            c2 += wk * d2
        bpp0, bpp1, bpp2 = sym_mul(ainv, p, -c0, -c1, -c2)  # b_pp = -A_p^-1 sum_q w_pq d_pq
        if p == i:
            bi0, bi1, bi2 = bpp0, bpp1, bpp2
        else:  # b_pi = w A_p^-1 d_pi, d_pi = -d_ip (i's entry t, the same bond)
            d0, d1, d2 = bond_vector(ctab, ccode[t])
            wt = bw[nbr_bond[t]]
            bi0, bi1, bi2 = sym_mul(ainv, p, -wt * d0, -wt * d1, -wt * d2)
        pp = _find_block(cols, lo, hi, p)
        for k2 in range(nbr_ptr[p] - 1, nbr_ptr[p + 1]):
            if k2 < nbr_ptr[p]:  # q = p
                q = p
                w0, w1, w2 = bpp0, bpp1, bpp2
                pq = pp
            else:
                if ctab[ccode[k2], 3] == 0.0:
                    continue
                q = np.int64(nbr_idx[k2])
                d0, d1, d2 = bond_vector(ctab, ccode[k2])
                wk = bw[nbr_bond[k2]]
                w0, w1, w2 = sym_mul(ainv, p, wk * d0, wk * d1, wk * d2)
                pq = _find_block(cols, lo, hi, q)
            for a in range(3):
                ba = bi0 if a == 0 else (bi1 if a == 1 else bi2)
                for b in range(3):
                    wb = w0 if b == 0 else (w1 if b == 1 else w2)
                    vals[base + 3 * a * cnt + 3 * pq + b] += cp * ba * wb


@numba.njit(inline="always", **JIT)
def _cube_rows(i, pcell, alive, frac, cells, kv_p, h, cols, lo, hi, base, vals):
    """Add particle i's block row of the cubes' volumetric stiffness: per live cube c at i
    (corner a), phi_c K_c h / 16 s_a s_b^T to the block of each corner b (the Hessian of
    1/2 phi_c K_c h^3 div_c^2, phi_c its solid fraction, div_c = sum_b s_b . u_b / (4 h); the two-hop pattern holds every
    corner of a live cube)."""
    cnt = hi - lo
    for a in range(8):
        c = pcell[i, a]
        if c < 0 or not alive[c]:
            continue
        coef = cube_modulus(cells, c, kv_p) * h / 16.0 * frac[c]
        if coef == 0.0:
            continue
        sa0, sa1, sa2 = corner_sign(a)
        for b in range(8):
            sb0, sb1, sb2 = corner_sign(b)
            pq = _find_block(cols, lo, hi, cells[c, b])
            if pq < 0:
                continue
            for r in range(3):
                sr = sa0 if r == 0 else (sa1 if r == 1 else sa2)
                vals[base + 3 * r * cnt + 3 * pq + 0] += coef * sr * sb0
                vals[base + 3 * r * cnt + 3 * pq + 1] += coef * sr * sb1
                vals[base + 3 * r * cnt + 3 * pq + 2] += coef * sr * sb2


@numba.njit(inline="always", **JIT)
def _clear_row(i, ptr, cols, vals):
    """Zero particle i's block row (its cnt 3x3 blocks from vals[base]); returns
    (lo, hi, cnt, base, pi), pi the position of its diagonal block in the row."""
    lo = ptr[i]
    hi = ptr[i + 1]
    cnt = hi - lo
    base = 9 * lo
    for t in range(9 * cnt):
        vals[base + t] = 0.0
    return lo, hi, cnt, base, _block_pos(cols, lo, hi, i) - lo


@numba.njit(inline="always", **JIT)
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

@numba.njit(parallel=True, **JIT)
def stiffness_values(nbr_ptr, nbr_idx, nbr_bond, bw, ccode, ctab, ainv, kn_p, ks_p, volume, kv_p,
                     volumetric, pcell, alive, frac, cells, spacing, ptr, cols, fixed, unit, vals):
    """Values of K (N/m) in the scalar CSR layout of scalar_row_starts: f_int = -K u is
    the total-form force of bond_forces + particle_update (Eqs. 11-20) for displacements u.

    Per bond of particle i (other end c, m = s n its unit vector seen from i, l0, k_n, k_s the
    means of the two particles' constants, Eqs. 12, 20, times the bond's weight bw):
      normal (Eq. 11):  f_i += k_n m m^T (u_c - u_i);
      shear (Eqs. 17-19): f_i += (k_s l0 / 2) P (eps_i + eps_c) m, P = I - m m^T, where
        eps_p m = sum_q M_pq (u_q - u_p), M_pq = ((w.m) I + w m^T) / 2, w = bw_pq A_p^-1 d_pq over
        p's active bonds (d_pq = x0_q - x0_p; ainv as kernels.ls_inverse, zero for a rank-deficient
        cluster);
      volumetric: the volumetric energy's stiffness, symmetric: per particle
        (_volumetric_rows), or per cube where the lattice has cubes (pcell rows, _cube_rows).
    fixed (N,3) bool: restrained dofs are eliminated, their rows become ``unit`` on the
    diagonal and zeros elsewhere, their columns zeros in the other rows (the caller moves the
    prescribed values to the right-hand side). All False gives K itself."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        lo, hi, cnt, base, pi = _clear_row(i, ptr, cols, vals)
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            g = ccode[k]
            lam = ctab[g, 3]
            if lam == 0.0:
                continue
            c = np.int64(nbr_idx[k])
            L = abs(lam)
            m0 = ctab[g, 0]
            m1 = ctab[g, 1]
            m2 = ctab[g, 2]
            wb = bw[nbr_bond[k]]
            kn = 0.5 * (kn_p[i] + kn_p[c]) * wb
            h = 0.25 * (ks_p[i] + ks_p[c]) * L * wb  # k_s l0 / 2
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
                pp = _block_pos(cols, lo, hi, p) - lo
                for k2 in range(nbr_ptr[p], nbr_ptr[p + 1]):
                    if ctab[ccode[k2], 3] == 0.0:
                        continue
                    q = nbr_idx[k2]
                    d0, d1, d2 = bond_vector(ctab, ccode[k2])
                    wk = bw[nbr_bond[k2]]  # the weighted least squares (step.local_strain)
                    w0, w1, w2 = sym_mul(ainv, p, wk * d0, wk * d1, wk * d2)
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
        if volumetric and pcell.shape[0]:
            _cube_rows(i, pcell, alive, frac, cells, kv_p, spacing, cols, lo, hi, base, vals)
        elif volumetric:
            _volumetric_rows(i, nbr_ptr, nbr_idx, nbr_bond, bw, ccode, ctab, ainv, volume, kv_p, cols, lo,
                             hi, base, vals)
        _eliminate_fixed(i, vals, base, cnt, lo, pi, cols, fixed, unit)

@numba.njit(parallel=True, **JIT)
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

@numba.njit(parallel=True, **JIT)
def csr_keep_fill(ptr, cols, sptr, vals, mask, indptr, out_idx, out_vals):
    """The kept entries (csr_keep_mask) of each scalar row of the block pattern (ptr, cols)
    (laid out as scalar_row_starts), in order, at indptr[r], with their scalar columns."""
    n = ptr.shape[0] - 1
    for i in prange(n):
        cnt = ptr[i + 1] - ptr[i]
        for a in range(3):
            r = 3 * i + a
            o = indptr[r]
            for t in range(cnt):
                col = 3 * cols[ptr[i] + t]
                for c in range(3):
                    e = sptr[r] + 3 * t + c
                    if mask[e]:
                        out_idx[o] = col + c
                        out_vals[o] = vals[e]
                        o += 1

@numba.njit(parallel=True, **JIT)
def spring_stiffness_pattern(nbr_ptr, nbr_idx, ccode, ctab):
    """Block CSR pattern (ptr (N+1,), cols (nnzb,)): row i holds the sorted particles {i} and
    its active-bond neighbours (ctab[ccode[k], 3] != 0), the one-hop stencil."""
    n = nbr_ptr.shape[0] - 1
    cnt = np.zeros(n, dtype=np.int64)
    for i in prange(n):
        c = 1
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if ctab[ccode[k], 3] != 0.0:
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
            if ctab[ccode[k], 3] != 0.0:
                cols[t] = nbr_idx[k]
                t += 1
        cols[lo:ptr[i + 1]] = np.sort(cols[lo:ptr[i + 1]])
    return ptr, cols

@numba.njit(inline="always", **JIT)
def _bond_spring(k, i, c, nbr_bond, bw, ccode, ctab, kn_p, ks_p, shear, kv_p, kv_to_kn, S):
    """The 3x3 spring block S of the CSR entry k (i -> c) of spring_stiffness_values, into S."""
    wb = bw[nbr_bond[k]]
    kn = 0.5 * (kn_p[i] + kn_p[c] + kv_to_kn * (kv_p[i] + kv_p[c])) * wb
    ks = 0.5 * (ks_p[i] + ks_p[c]) * shear * wb
    g = ccode[k]
    for a in range(3):
        for b in range(3):
            S[a, b] = (kn - ks) * ctab[g, a] * ctab[g, b]
        S[a, a] += ks


@numba.njit(parallel=True, **JIT)
def spring_stiffness_values(nbr_ptr, nbr_idx, nbr_bond, bw, ccode, ctab, kn_p, ks_p, shear, kv_p,
                            kv_to_kn, ptr, cols, fixed, unit, vals):
    """Values (N/m, scalar CSR layout of scalar_row_starts over spring_stiffness_pattern)
    of the symmetric two-particle spring matrix: per active bond (i, c), m its unit vector,
    k_n, k_s the means of the two particles' constants (Eqs. 12, 20) times the bond's weight bw,
        S = k_n m m^T + shear k_s (I - m m^T),   S_ii += S,  S_ic -= S
    (shear = 0: the normal springs of Eq. 11 alone; shear = 1: the shear term of Eqs. 17-19
    for an affine displacement, k_s P (u_c - u_i), as a two-particle spring). The volumetric
    energy (two-hop) is stood in for by normal springs of the same bulk stiffness:
    k_n += kv_to_kn K_v (bond mean; kv_to_kn = 3 / alpha_3D, since normal springs at nu = 1/4
    give K = alpha_3D k_n / 3), positive definite and spectrally equivalent to it (the shear
    stiffness it adds, 3/5 K_v, is the price). ``fixed``, ``unit``: eliminated dofs as in
    stiffness_values."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        lo, hi, cnt, base, pi = _clear_row(i, ptr, cols, vals)
        S = np.empty((3, 3))
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if ctab[ccode[k], 3] == 0.0:
                continue
            c = np.int64(nbr_idx[k])
            _bond_spring(k, i, c, nbr_bond, bw, ccode, ctab, kn_p, ks_p, shear, kv_p, kv_to_kn, S)
            pc = _block_pos(cols, lo, hi, c) - lo
            for a in range(3):
                for b in range(3):
                    vals[base + 3 * a * cnt + 3 * pi + b] += S[a, b]
                    vals[base + 3 * a * cnt + 3 * pc + b] -= S[a, b]
        _eliminate_fixed(i, vals, base, cnt, lo, pi, cols, fixed, unit)


@numba.njit(parallel=True, **JIT)
def spring_diagonal(nbr_ptr, nbr_idx, nbr_bond, bw, ccode, ctab, kn_p, ks_p, shear, kv_p, kv_to_kn,
                    fixed, unit, out):
    """out (N, 3): the diagonal of the spring matrix of spring_stiffness_values (N/m), fixed
    dofs ``unit`` (the fine level's Jacobi smoother of the multigrid preconditioner)."""
    n = nbr_ptr.shape[0] - 1
    for i in prange(n):
        S = np.empty((3, 3))
        d0 = 0.0
        d1 = 0.0
        d2 = 0.0
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if ctab[ccode[k], 3] == 0.0:
                continue
            _bond_spring(k, i, np.int64(nbr_idx[k]), nbr_bond, bw, ccode, ctab, kn_p, ks_p, shear, kv_p,
                         kv_to_kn, S)
            d0 += S[0, 0]
            d1 += S[1, 1]
            d2 += S[2, 2]
        out[i, 0] = unit if fixed[i, 0] else d0
        out[i, 1] = unit if fixed[i, 1] else d1
        out[i, 2] = unit if fixed[i, 2] else d2


@numba.njit(**JIT)
def _coarse_row(a, ch_ptr, ch, parents, nbr_ptr, nbr_idx, ccode, ctab):
    """Sorted unique coarse nodes coupled to coarse node a through the bonds of its fine
    children (a itself included): the block row a of P^T S P."""
    m = 1
    for t in range(ch_ptr[a], ch_ptr[a + 1]):
        i = ch[t]
        m += parents.shape[1] * (1 + nbr_ptr[i + 1] - nbr_ptr[i])
    cand = np.empty(m, dtype=np.int64)
    cand[0] = a
    m = 1
    for t in range(ch_ptr[a], ch_ptr[a + 1]):
        i = ch[t]
        for q in range(parents.shape[1]):
            if parents[i, q] >= 0:
                cand[m] = parents[i, q]
                m += 1
        for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
            if ctab[ccode[k], 3] == 0.0:
                continue
            j = nbr_idx[k]
            for q in range(parents.shape[1]):
                if parents[j, q] >= 0:
                    cand[m] = parents[j, q]
                    m += 1
    return _sorted_unique(cand[:m])


@numba.njit(parallel=True, **JIT)
def coarse_spring_pattern(ch_ptr, ch, parents, nbr_ptr, nbr_idx, ccode, ctab):
    """Block CSR pattern (ptr (Nc+1,), cols) of the Galerkin coarse spring matrix P^T S P over
    the bonds with ctab[ccode[k], 3] != 0: coarse node a's row holds the coarse parents of its
    children and of their neighbours, a itself always included."""
    nc = ch_ptr.shape[0] - 1
    cnt = np.zeros(nc, dtype=np.int64)
    for a in prange(nc):
        cnt[a] = _coarse_row(a, ch_ptr, ch, parents, nbr_ptr, nbr_idx, ccode, ctab).shape[0]
    ptr = np.zeros(nc + 1, dtype=np.int64)
    for a in range(nc):
        ptr[a + 1] = ptr[a] + cnt[a]
    cols = np.empty(ptr[nc], dtype=np.int64)
    for a in prange(nc):
        row = _coarse_row(a, ch_ptr, ch, parents, nbr_ptr, nbr_idx, ccode, ctab)
        for t in range(row.shape[0]):
            cols[ptr[a] + t] = row[t]
    return ptr, cols


@numba.njit(parallel=True, **JIT)
def coarse_spring_values(ch_ptr, ch, chw, parents, weights, live, inv, nbr_ptr, nbr_idx, nbr_bond,
                         bw, ccode, ctab, kn_p, ks_p, shear, kv_p, kv_to_kn, ptr, cols, unit, vals):
    """Values (N/m, the scalar layout of scalar_row_starts over coarse_spring_pattern)
    of A_c = P^T S P, assembled bond by bond without S: S the spring matrix of
    spring_stiffness_values, P the interpolation: fine particle i's component d is
    sum over its coarse parents p of weights[i, q] live[p, d] inv[i, d] U_p,d (live: the coarse
    dofs kept; inv: 1 / the sum of the kept weights, 0 for a fixed dof). Row (a, c) sums, over
    the children i of a and i's bonds (i, j) with spring block S_ij, P_ia,c S_ij[c, :]
    (P_i - P_j). A coarse dof that is not live gets ``unit`` on its diagonal and nothing else."""
    nc = ch_ptr.shape[0] - 1
    npar = parents.shape[1]
    for a in prange(nc):
        lo, hi, cnt, base, pa = _clear_row(a, ptr, cols, vals)
        S = np.empty((3, 3))
        wa = np.empty(3)
        wd = np.empty(3)
        for t in range(ch_ptr[a], ch_ptr[a + 1]):
            i = ch[t]
            for c in range(3):
                wa[c] = chw[t] * inv[i, c] if live[a, c] else 0.0
            if wa[0] == 0.0 and wa[1] == 0.0 and wa[2] == 0.0:
                continue
            for k in range(nbr_ptr[i], nbr_ptr[i + 1]):
                if ctab[ccode[k], 3] == 0.0:
                    continue
                j = np.int64(nbr_idx[k])
                _bond_spring(k, i, j, nbr_bond, bw, ccode, ctab, kn_p, ks_p, shear, kv_p, kv_to_kn, S)
                for side in range(2):
                    node = i if side == 0 else j
                    sign = 1.0 if side == 0 else -1.0
                    for q in range(npar):
                        p = parents[node, q]
                        if p < 0:
                            continue
                        for d in range(3):
                            wd[d] = sign * weights[node, q] * inv[node, d] if live[p, d] else 0.0
                        pos = base + 3 * (_block_pos(cols, lo, hi, p) - lo)
                        for c in range(3):
                            if wa[c] == 0.0:
                                continue
                            rs = pos + 3 * c * cnt
                            for d in range(3):
                                vals[rs + d] += wa[c] * S[c, d] * wd[d]
        for c in range(3):
            if not live[a, c]:
                rs = base + 3 * c * cnt
                for t in range(3 * cnt):
                    vals[rs + t] = 0.0
                vals[rs + 3 * pa + c] = unit


@numba.njit(parallel=True, **JIT)
def interpolate_add(rows, parents, weights, live, inv, xc, y):
    """y[3 t + c] += (P xc) of fine dof (rows[t], c): the sum over its kept parents p =
    parents[i, q] (live[p, c]) of weights[i, q] inv[i, c] xc[3 p + c] (the multigrid's
    interpolation, never assembled; inv 0 for a fixed dof)."""
    for t in prange(rows.shape[0]):
        i = rows[t]
        for c in range(3):
            if inv[i, c] == 0.0:
                continue
            s = 0.0
            for q in range(parents.shape[1]):
                p = parents[i, q]
                if p >= 0 and live[p, c]:
                    s += (weights[i, q] * inv[i, c]) * xc[3 * p + c]
            y[3 * t + c] += s


@numba.njit(parallel=True, **JIT)
def restrict(ch_ptr, ch, chw, row_of, live, inv, y, xc):
    """xc[3 p + c] = (P^T y) of coarse dof (p, c): the sum over p's children i that are rows
    of P (t = row_of[i] >= 0) of chw inv[i, c] y[3 t + c], 0 where the dof is not kept
    (interpolate_add's transpose, each coarse dof summed by itself: no race)."""
    for p in prange(ch_ptr.shape[0] - 1):
        for c in range(3):
            s = 0.0
            if live[p, c]:
                for k in range(ch_ptr[p], ch_ptr[p + 1]):
                    i = ch[k]
                    t = row_of[i]
                    if t >= 0 and inv[i, c] != 0.0:
                        s += (chw[k] * inv[i, c]) * y[3 * t + c]
            xc[3 * p + c] = s


@numba.njit(parallel=True, **JIT)
def kept_inverse(parents, weights, live, fixed, inv):
    """inv[i, c] = 1 / (sum of weights[i, q] over the parents p = parents[i, q] with live[p, c]),
    0 where fixed[i, c] or no parent is kept (the multigrid's scaled interpolation weights)."""
    for i in prange(parents.shape[0]):
        for c in range(3):
            s = 0.0
            for q in range(parents.shape[1]):
                p = parents[i, q]
                if p >= 0 and live[p, c]:
                    s += np.float64(weights[i, q])
            inv[i, c] = 1.0 / s if (s > 0.0 and not fixed[i, c]) else 0.0
