"""Implicit quasi-static DLSM: the lattice stiffness assembled as a sparse matrix and solved.

The force function is exactly the explicit engine's (normal springs plus the shear term from the
bond-averaged least-squares strain, Eqs. 11-20), written for small displacements ``u`` from the
reference positions. It is linear in ``u`` for given spring constants, so

    f_int(u) = -K u,      K = D diag(k_n n n^T) D^T  -  D diag(k_s l P) N E,

with
  D  (3N x 3B) bond incidence: +1 on the bond's first particle i, -1 on its second j;
  E  (9N x 3N) per-particle symmetric least-squares strain, eps_p = sym(sum_q (u_q - u_p) w_pq^T),
     w_pq = A_p^-1 (x_q - x_p), A_p = sum_q (x_q - x_p)(x_q - x_p)^T      (Eq. 19's particle strain);
  N  (3B x 9N) bond strain times the bond direction, (eps_i + eps_j)/2 . n (Eq. 19);
  P = I - n n^T projects onto the bond's shear plane and l is the bond length (Eq. 18).

The shear term couples a bond to the neighbours of both its particles, and K is not symmetric
(SPEC.md measured 2 % asymmetry at nu = 0.3), so the Krylov method is GMRES, not CG.
Sign convention: tension positive; ``f_int`` is the force the bonds exert on the particles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from dlsm.lattice import Lattice


def _bond_mask(lattice: Lattice, intact: np.ndarray | None) -> np.ndarray:
    if intact is None:
        return np.ones(lattice.n_bonds, dtype=bool)
    return np.asarray(intact, dtype=bool)


def incidence(lattice: Lattice) -> sp.csr_matrix:
    """D (3N x 3B): column block b has +I at particle i and -I at particle j."""
    B, N = lattice.n_bonds, lattice.n_particles
    b = np.arange(B)
    rows, cols, vals = [], [], []
    for a in range(3):
        rows += [3 * lattice.bond_i + a, 3 * lattice.bond_j + a]
        cols += [3 * b + a, 3 * b + a]
        vals += [np.ones(B), -np.ones(B)]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * N, 3 * B))


def strain_operator(lattice: Lattice, intact: np.ndarray | None = None) -> sp.csr_matrix:
    """E (9N x 3N): u -> the symmetric least-squares strain of every particle, row-major 3x3.

    Only intact bonds enter a particle's cluster. A particle with a rank-deficient cluster (fewer
    than three non-coplanar intact neighbours) gets zero strain.
    """
    mask = _bond_mask(lattice, intact)
    N = lattice.n_particles
    bi, bj = lattice.bond_i[mask], lattice.bond_j[mask]
    # each bond seen from both ends: (p, q, dx = x_q - x_p)
    p = np.concatenate([bi, bj])
    q = np.concatenate([bj, bi])
    dx = lattice.x0[q] - lattice.x0[p]
    A = np.zeros((N, 3, 3))
    np.add.at(A, p, dx[:, :, None] * dx[:, None, :])
    ok = np.linalg.matrix_rank(A, tol=1e-12 * lattice.spacing**2) == 3
    Ainv = np.zeros_like(A)
    Ainv[ok] = np.linalg.inv(A[ok])
    w = np.einsum("kab,kb->ka", Ainv[p], dx)  # (2B, 3)
    rows, cols, vals = [], [], []
    for a in range(3):
        for c in range(3):
            # grad u: G_p[a, c] = sum_q (u_q,a - u_p,a) w_pq,c ; eps = (G + G^T)/2
            for (r_a, r_c) in ((a, c), (c, a)):
                r = 9 * p + 3 * r_a + r_c
                rows += [r, r]
                cols += [3 * q + a, 3 * p + a]
                vals += [0.5 * w[:, c], -0.5 * w[:, c]]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(9 * N, 3 * N))


def stiffness_matrix(lattice: Lattice, kn: np.ndarray, ks: np.ndarray,
                     intact: np.ndarray | None = None) -> sp.csr_matrix:
    """K (3N x 3N) with f_int = -K u, for per-bond spring constants ``kn``, ``ks`` (N/m).

    Broken bonds (``intact`` False) carry no force and leave the strain clusters.
    """
    mask = _bond_mask(lattice, intact)
    B, N = lattice.n_bonds, lattice.n_particles
    n, l0 = lattice.n0, lattice.l0
    kn_eff = np.where(mask, kn, 0.0)
    ks_eff = np.where(mask, ks, 0.0)
    D = incidence(lattice)
    nn = n[:, :, None] * n[:, None, :]
    Kn = _block_diag(kn_eff[:, None, None] * nn)
    P = np.eye(3)[None] - nn
    Ks = _block_diag((ks_eff * l0)[:, None, None] * P)
    # N (3B x 9N): t_b,a = sum_c (eps_i + eps_j)[a, c] n_c / 2      (Eq. 19 times n)
    b = np.arange(B)
    rows, cols, vals = [], [], []
    for a in range(3):
        for c in range(3):
            for part in (lattice.bond_i, lattice.bond_j):
                rows.append(3 * b + a)
                cols.append(9 * part + 3 * a + c)
                vals.append(0.5 * n[:, c])
    Nop = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=(3 * B, 9 * N))
    E = strain_operator(lattice, mask)
    K = D @ Kn @ D.T - D @ (Ks @ (Nop @ E))
    return K.tocsr()


def _block_diag(blocks: np.ndarray) -> sp.csr_matrix:
    """Block-diagonal CSR matrix from (B, 3, 3) blocks."""
    B = blocks.shape[0]
    indptr = np.arange(0, 9 * B + 1, 3)
    indices = (3 * np.arange(B)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, axis=1)
    return sp.csr_matrix((blocks.reshape(-1), indices.reshape(-1), indptr), shape=(3 * B, 3 * B))


@dataclass
class StaticSolution:
    """Displacements (N, 3) in m, reactions (N, 3) in N (on constrained dofs), solver figures."""

    u: np.ndarray
    reaction: np.ndarray
    iterations: int
    residual: float
    dofs: int


def solve_static(K: sp.csr_matrix, f_ext: np.ndarray, fixed: np.ndarray,
                 u_fixed: np.ndarray | None = None, *, rtol: float = 1e-10,
                 direct_below: int = 60_000) -> StaticSolution:
    """Solve K u = f_ext with u[fixed] = u_fixed.

    ``f_ext`` (N, 3) external forces, N; ``fixed`` (N, 3) bool mask of prescribed dofs;
    ``u_fixed`` (N, 3) their values (default 0). Direct sparse LU below ``direct_below`` free
    dofs, else GMRES (K is not symmetric) with an incomplete-LU preconditioner.
    """
    n = K.shape[0]
    fixed_flat = np.asarray(fixed, dtype=bool).reshape(-1)
    ub = np.zeros(n) if u_fixed is None else np.asarray(u_fixed, float).reshape(-1)
    ub = np.where(fixed_flat, ub, 0.0)
    free = np.flatnonzero(~fixed_flat)
    rhs = f_ext.reshape(-1)[free] - (K @ ub)[free]
    Kff = K[free][:, free].tocsc()
    iters = 1
    if free.size <= direct_below:
        uf = spla.spsolve(Kff, rhs)
    else:
        ilu = spla.spilu(Kff, drop_tol=1e-5, fill_factor=20)
        M = spla.LinearOperator(Kff.shape, ilu.solve)
        count = [0]

        def cb(_):
            count[0] += 1

        uf, info = spla.gmres(Kff, rhs, M=M, rtol=rtol, restart=200, maxiter=2000, callback=cb,
                              callback_type="pr_norm") if _has_rtol() else spla.gmres(
            Kff, rhs, M=M, tol=rtol, restart=200, maxiter=2000, callback=cb, callback_type="pr_norm")
        iters = count[0]
        if info != 0:
            raise RuntimeError(f"GMRES did not converge (info={info}) on {free.size} dofs")
    u = ub.copy()
    u[free] = uf
    r = K @ u - f_ext.reshape(-1)
    res = float(np.linalg.norm(r[free]) / max(np.linalg.norm(f_ext.reshape(-1)[free]) + np.linalg.norm((K @ ub)[free]), 1e-300))
    reaction = np.where(fixed_flat, r, 0.0).reshape(-1, 3)
    return StaticSolution(u=u.reshape(-1, 3), reaction=reaction, iterations=iters, residual=res,
                          dofs=int(free.size))


def _has_rtol() -> bool:
    import inspect

    return "rtol" in inspect.signature(spla.gmres).parameters
