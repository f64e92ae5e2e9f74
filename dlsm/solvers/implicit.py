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


def krylov_solve(A: sp.csr_matrix, b: np.ndarray, rtol: float = 1e-9,
                 direct_below: int = 6000) -> tuple[np.ndarray, int]:
    """Solve A x = b; returns (x, iterations).

    Sparse LU below ``direct_below`` unknowns (3-D lattices fill in badly beyond that); above it
    PETSc's GMRES (A is not symmetric) preconditioned by smoothed-aggregation AMG (GAMG), through
    petsc4py, which Debian installs with dolfinx. Raises RuntimeError if GMRES does not converge.
    """
    n = A.shape[0]
    if n == 0:
        return np.zeros(0), 0
    if n <= direct_below:
        return spla.spsolve(A.tocsc(), b), 1
    from petsc4py import PETSc

    A = A.tocsr()
    A.sort_indices()
    M = PETSc.Mat().createAIJ(size=A.shape, csr=(A.indptr.astype(PETSc.IntType),
                                                 A.indices.astype(PETSc.IntType), A.data),
                              comm=PETSc.COMM_SELF)
    rhs = M.createVecLeft()
    rhs.array[:] = b
    x = M.createVecRight()
    ksp = PETSc.KSP().create(comm=PETSc.COMM_SELF)
    ksp.setOperators(M)
    # Measured on the notch lattice (37,000 unknowns): GAMG with its default Chebyshev smoother
    # (which assumes a symmetric positive definite operator) stalls on this non-symmetric K;
    # a few GMRES iterations as smoother converge in ~65 outer iterations. The smoother is not
    # a fixed linear operator, hence flexible GMRES outside.
    prefix = f"dlsm_{id(ksp)}_"
    opts = PETSc.Options()
    for key, val in {"ksp_type": "fgmres", "ksp_gmres_restart": 100, "pc_type": "gamg",
                     "mg_levels_ksp_type": "gmres", "mg_levels_ksp_max_it": 3,
                     "mg_levels_pc_type": "bjacobi"}.items():
        opts[prefix + key] = val
    ksp.setOptionsPrefix(prefix)
    ksp.setFromOptions()
    ksp.setTolerances(rtol=rtol, atol=0.0, max_it=3000)
    ksp.solve(rhs, x)
    reason = ksp.getConvergedReason()
    its = ksp.getIterationNumber()
    out = x.array.copy()
    for obj in (ksp, M, rhs, x):
        obj.destroy()
    for key in list(opts.getAll()):
        if key.startswith(prefix):
            opts.delValue(key)
    if reason <= 0:
        raise RuntimeError(f"GMRES+GAMG did not converge on {n} unknowns (reason {reason}, {its} iterations)")
    return out, its


@dataclass
class ImplicitStep:
    """One equilibrium solve: unknowns, Krylov iterations, unbalanced-force ratio after it."""

    dofs: int
    iterations: int
    ratio: float


def equilibrium_step(st, du_prescribed: np.ndarray | None = None, rtol: float = 1e-9) -> ImplicitStep:
    """Bring a state to equilibrium with one tangent solve, the implicit twin of relaxing it.

    Solves K du = r, r the unbalanced force (external plus bond forces, N) on the free dofs of the
    placed particles, with du = ``du_prescribed`` (N, 3) on restrained dofs (zero if None).
    Then updates exactly as the explicit engine does, with the field du in place of v dt:
    bond forces F += k du (Eqs. 11, 17, current tangent stiffnesses), fabric stress (Eq. 24),
    and, for Duncan-Chang, E_t, nu_t, k_n, k_s per particle. For a linear-elastic state starting
    from rest one step is the exact static answer; for Duncan-Chang, repeating it is an
    equilibrium iteration with the tangent stiffness.
    """
    from dlsm import kernels

    lat = st.lattice
    intact = st.bond_state == kernels.BOND_ACTIVE
    kn_b = 0.5 * (st.kn_p[st.bond_i] + st.kn_p[st.bond_j])
    ks_b = 0.5 * (st.ks_p[st.bond_i] + st.ks_p[st.bond_j])
    K = stiffness_matrix(lat, kn_b, ks_b, intact)
    fixed = st.dof_fixed | ~st.active[:, None]
    fixed_flat = fixed.reshape(-1)
    du = np.zeros(3 * lat.n_particles)
    if du_prescribed is not None:
        du[fixed_flat] = np.asarray(du_prescribed, float).reshape(-1)[fixed_flat]
    du[~st.active.repeat(3)] = 0.0
    _update_forces(st)
    r = st.force.reshape(-1) - K @ du
    free = np.flatnonzero(~fixed_flat)
    x, its = krylov_solve(K[free][:, free], r[free], rtol=rtol)
    du[free] = x
    du = du.reshape(-1, 3)
    st.u += du
    strain = np.zeros_like(st.strain)
    kernels.local_strain(st.nbr_ptr, st.nbr_idx, st.cgeo, du, st.ainv, strain)
    kernels.surface_stress_update(st.surface_idx, st.surface_normal, st.surface_shear, st.active,
                                  st.kn_p, st.ks_p, strain, 1.0, True, st.surface_stress)
    kernels.bond_forces(st.bond_i, st.bond_j, st.bgeo, st.bond_state, du, strain, st.kn_p,
                        st.ks_p, st.bforce, 1.0, True, False, st.u, st.un_ref, st.un_star,
                        st.just_broken)
    _update_forces(st, dc=st.is_dc)
    ratio = unbalanced(st)
    return ImplicitStep(dofs=int(free.size), iterations=its, ratio=ratio)


def _update_forces(st, dc: bool = False) -> None:
    """force = f_ext + bond forces, fabric stress and (``dc``) the DC update; no motion."""
    from dlsm import kernels

    st.v[:] = 0.0
    kernels.particle_update(
        st.nbr_ptr, st.nbr_bond, st.cgeo, st.bforce, st.fext, st.volume,
        st.active, st.dof_fixed, st.v_presc, st.m_inert, 0.0, 0.0, st.v, st.u, st.force,
        st.stress, st.surface_stress, True, dc, False, st.packed, st.alpha3d, st.E_t, st.nu_t, st.kn_p,
        st.ks_p, st.dc_flags)


def unbalanced(st) -> float:
    """The explicit engine's unbalanced-force ratio of the current state."""
    from dlsm.solvers.explicit import unbalanced_ratio

    return float(unbalanced_ratio(st))


@dataclass(frozen=True)
class ImplicitSettings:
    """tol: unbalanced-force ratio that ends an increment's equilibrium iterations (the explicit
    driver's criterion); max_iterations: tangent solves per increment (hitting it is recorded
    and warned about, never silent); rtol: Krylov tolerance of each solve."""

    tol: float = 1e-5
    max_iterations: int = 30
    rtol: float = 1e-9


def quasi_static(st, cond, increments, settings: ImplicitSettings = ImplicitSettings(),
                 measure_sets: list[str] | None = None, progress: bool = True):
    """The implicit twin of :func:`dlsm.solvers.explicit.quasi_static`: same increments, same
    placement rules (staged construction), same :class:`History` (``steps`` counts solves).

    Per increment: place the named sets, apply the load factors, move displacement controls to
    their targets, then tangent solves (:func:`equilibrium_step`) until the unbalanced-force
    ratio is below ``settings.tol``.
    """
    import sys

    from dlsm.conditions import activate
    from dlsm.errors import InputError
    from dlsm.solvers.explicit import History, Progress, record
    from dlsm.state import update_dc

    sets = list(measure_sets or [])
    for name in sets:
        if name not in st.lattice.sets:
            raise InputError(f"quasi-static: no particle set {name!r} to measure")
    hist = History()
    bar = Progress(len(increments), "dlsm implicit", enabled=progress)
    for k, incr in enumerate(increments):
        for s_name in incr.activate:
            activate(st, cond.set(s_name))
        if incr.activate and st.is_dc:
            update_dc(st)
        for name in incr.factors:
            if name not in cond.loads:
                raise InputError(f"increment {k}: no load named {name!r} (have {sorted(cond.loads)})")
        cond.factors.update({n: float(f) for n, f in incr.factors.items()})
        cond.apply(st)
        du0 = np.zeros_like(st.u)
        for name, target in incr.displacements_m.items():
            if name not in cond.controls:
                raise InputError(f"increment {k}: no displacement control {name!r}")
            idx, c = cond.controls[name]
            du0[idx, c] = float(target) - st.u[idx, c]
        solves, ratio = 0, np.inf
        while solves < settings.max_iterations:
            res = equilibrium_step(st, du0 if solves == 0 else None, settings.rtol)
            solves += 1
            ratio = res.ratio
            if not np.isfinite(ratio):
                raise FloatingPointError(f"implicit solver: non-finite state in increment {k + 1}")
            if ratio < settings.tol:
                break
        converged = ratio < settings.tol
        hist.label.append(incr.label or f"increment {k + 1}")
        hist.steps.append(solves)
        hist.ratio.append(ratio)
        hist.converged.append(converged)
        hist.factors.append(dict(cond.factors))
        hist.broken.append(0)
        hist.mass_scaling.append((1.0, 1.0))
        hist.dt.append(0.0)
        record(st, hist, sets)
        bar.update(k + 1)
        if not converged:
            bar.close()
            sys.stderr.write(f"dlsm: warning: {hist.label[-1]}: {solves} implicit solves left the "
                             f"unbalanced-force ratio at {ratio:.2e} > tol {settings.tol:.1e}\n")
    bar.close()
    return hist
