"""The matrix-free path's two-level geometric multigrid (dlsm.solvers.implicit.multigrid): the
coarse matrix is the Galerkin product P^T S P of the spring matrix, assembled bond by bond
without S; the interpolation reproduces rigid translations and has full column rank next to
voids, fixed faces and unplaced layers; a solve converges in as few Krylov iterations as GAMG
on the whole spring matrix."""

import numpy as np
import pytest
import scipy.sparse as sp
from test_checkpoint_implicit import dc_column

from dlsm.geometry.scenes import notch_plate
from dlsm.solvers import implicit as im
from dlsm.solvers.implicit import multigrid
from dlsm.solvers.implicit.assembly import solver_fixed
from verification.scenes.notch import notch_state

pytest.importorskip("petsc4py")


def _systems(st, fixed):
    """(the spring matrix S of GAMG's path, the multigrid's system) assembled for ``st``."""
    springs = im.LinearSystem(im.LinearSystemSettings(matrix_free=True, multigrid=False))
    springs.assemble(st, fixed)
    mg = im.LinearSystem(im.LinearSystemSettings(matrix_free=True))
    mg.assemble(st, fixed)
    return springs.matrix(), mg


def _interpolation(mg, st, fixed) -> sp.csr_matrix:
    """P as a matrix, column by column from the shell's product, and checked against its
    transpose product (the restriction PCMG applies) on random vectors."""
    interp = multigrid.Interpolation(mg._coarse, multigrid.kept_weights(mg._coarse, fixed))
    n, nc = 3 * st.n_particles, 3 * mg._coarse.n_coarse
    cols = []
    for j in range(nc):
        e, y = np.zeros(nc), np.zeros(n)
        e[j] = 1.0
        interp.apply(e, y)
        cols.append(sp.csc_matrix(y[:, None]))
    P = sp.hstack(cols).tocsr()
    rng = np.random.default_rng(1)
    r, xc = rng.normal(size=n), np.empty(nc)
    interp.apply_transpose(r, xc)
    # the same products in another order: round-off of a few terms
    assert np.allclose(xc, P.T @ r, rtol=0, atol=1e-14 * np.abs(r).sum())
    return P


def _notch():
    st, cond = notch_state(notch_plate(), 5e-3)  # a cut lattice: the notch's arc, rollers
    cond.apply(st)
    return st, solver_fixed(st)


def _column():
    st, cond, _ = dc_column()  # two layers placed of four: two unplaced (fixed) above them
    for layer in ("L0", "L1"):
        st.active[st.lattice.sets[layer]] = True
    st.refresh_geometry()
    cond.apply(st)
    return st, solver_fixed(st)


@pytest.mark.parametrize("make", [_notch, _column], ids=["notch", "staged column"])
def test_the_coarse_matrix_is_the_galerkin_product_of_the_springs(make):
    st, fixed = make()
    S, mg = _systems(st, fixed)
    assert mg._coarse, "a grid lattice takes the multigrid"
    P = _interpolation(mg, st, fixed)
    Ac = mg.matrix().toarray()
    ref = (P.T @ S @ P).toarray()
    live = np.asarray(abs(P).sum(axis=0)).ravel() > 0
    assert 0 < live.sum() < live.size  # both kinds of coarse dofs are there
    # the same sums in another order: round-off of ~100 terms per entry
    scale = np.max(np.abs(ref))
    assert np.max(np.abs((Ac - ref)[np.ix_(live, live)])) <= 1e-13 * scale
    # a coarse dof nothing interpolates from is decoupled, with a positive diagonal
    dead = np.nonzero(~live)[0]
    assert np.all(Ac[dead, dead] > 0)
    off = Ac[dead].copy()
    off[np.arange(dead.size), dead] = 0.0
    assert np.all(off == 0.0)


@pytest.mark.parametrize("make", [_notch, _column], ids=["notch", "staged column"])
def test_the_interpolation_keeps_translations_and_full_rank(make):
    st, fixed = make()
    _, mg = _systems(st, fixed)
    P = _interpolation(mg, st, fixed)
    free = ~fixed.reshape(-1)
    live = np.asarray(abs(P).sum(axis=0)).ravel() > 0
    for c in range(3):  # a coarse translation moves every free fine dof of that component by 1
        t = np.zeros(P.shape[1])
        t[c::3] = 1.0
        moved = P @ t
        comp = np.zeros(P.shape[0], dtype=bool)
        comp[c::3] = True
        has = free & comp & (np.asarray(abs(P).sum(axis=1)).ravel() > 0)
        assert np.allclose(moved[has], 1.0, rtol=0, atol=1e-14)
        assert np.all(moved[~free] == 0.0)
    # full column rank on the kept dofs: A_c is not singular (the unscaled weights next to the
    # unplaced layers made it so: two coarse layers interpolating to one fine layer)
    Pl = P[:, live]
    ev = np.linalg.eigvalsh((Pl.T @ Pl).toarray())  # the squared singular values of P
    assert ev.min() > 0.01 * ev.max()


def test_a_multigrid_solve_converges_as_fast_as_gamg_on_the_springs():
    """The notch plate at 2.5 mm (a cut lattice, k_s < 0): the same answer to the Krylov
    tolerance and no more iterations than GAMG on the whole spring matrix, +20 % (measured:
    22 against 23)."""
    st, cond = notch_state(notch_plate(), 2.5e-3)
    cond.apply(st)
    fixed = solver_fixed(st)
    rng = np.random.default_rng(3)
    b = rng.normal(size=3 * st.n_particles)
    b[fixed.reshape(-1)] = 0.0
    out = {}
    for flag in (False, True):
        system = im.LinearSystem(im.LinearSystemSettings(matrix_free=True, multigrid=flag))
        system.assemble(st, fixed)
        out[flag] = system.solve(st, b, 1e-8)
        assert system.operator is not None
        x = out[flag][0]
        r = b - system.operator.apply(x)
        assert np.linalg.norm(r) <= 1.01e-8 * np.linalg.norm(b)  # right preconditioning
        system.close()
    assert out[True][1] <= 1.2 * out[False][1]
