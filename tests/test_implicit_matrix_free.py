"""The implicit solver's matrix-free path (dlsm.solvers.implicit.KOperator, GAMG on the one-hop
spring matrix) against its assembled path: the same operator and the same answers, on small
lattices with restrained dofs, an unplaced group and, for Duncan-Chang, non-uniform tangents."""

import numpy as np
import pytest

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import implicit as im
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.solvers.run import Increment
from dlsm.solvers.implicit.assembly import eliminated_unit, index_dtype
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN

pytest.importorskip("petsc4py")


def _box(material, scale_m=2.0e-3):
    """7 x 6 x 8 box, top layer not placed, rollers on x0/y0/z0, pressure on x1 and shear on
    y1 (the restrained dofs and the unplaced group both eliminated)."""
    lat = cubic_box_lattice((7, 6, 8), scale_m)
    active = lat.x0[:, 2] < lat.x0[:, 2].max() - 1e-9
    st = new_state(lat, material, 2000.0, EngineSettings(), active=active)
    cond = Conditions(lat)
    for a in range(3):
        cond.roller(measure.face_pair(a)[0], a)
    cond.pressure("x1", 1.0e5)
    cond.traction("y1", (0.0, 0.0, 2.0e4))
    return st, cond


def _le():
    return _box(ElasticMaterial(30.0e9, 0.3))


def _dc():
    st, cond = _box(DCMaterial(TABLE1["I"], DCSettings(nu_cap=0.25)))
    return st, cond


def test_operator_is_the_assembled_matrix():
    for make in (_le, _dc):
        st, cond = make()
        cond.apply(st)
        rng = np.random.default_rng(3)
        st.kn_p *= rng.uniform(0.5, 2.0, st.n_particles)  # tangent contrast, as DC leaves
        st.ks_p *= rng.uniform(0.5, 2.0, st.n_particles)
        live = np.flatnonzero(st.bond_state == BOND_ACTIVE)
        st.bond_state[rng.choice(live, 40, replace=False)] = BOND_BROKEN
        st.refresh_geometry()
        fixed = im.solver_fixed(st)
        assert np.any(~st.active) and np.any(st.dof_fixed)
        unit = eliminated_unit(st)
        pat = im.stiffness_pattern(st)
        A = im.stiffness_values(st, pat, fixed, unit)
        import scipy.sparse as sp

        A = sp.csr_matrix((A, pat.scalar_columns(), pat.sptr), shape=(pat.n_dofs, pat.n_dofs))
        op = im.KOperator(st, fixed, unit)
        for _ in range(3):
            v = rng.normal(size=pat.n_dofs)
            ref = A @ v
            # both are the same sums of ~100 terms per row in another order: round-off
            assert np.max(np.abs(op.apply(v) - ref)) <= 1e-12 * np.max(np.abs(ref))


def _solve(make, matrix_free, increments, settings):
    st, cond = make()
    system = im.LinearSystem(im.LinearSystemSettings(matrix_free=matrix_free, direct_below=0))
    stats = im.ImplicitStats()
    hist = im.quasi_static(st, cond, increments, settings, progress=False, stats=stats,
                           system=system)
    mode = system.mode
    system.close()
    assert all(hist.converged)
    return st, mode, stats


@pytest.mark.parametrize("make", [_le, _dc], ids=["LE", "DC"])
def test_matrix_free_gives_the_assembled_answer(make):
    """Same increments, same state: the displacements agree to the Krylov tolerance (1e-9 on
    the residual, K's condition number ~1e3 on this box: ~1e-6 of the displacement), for DC
    along a load path of several tangent solves to the equilibrium tolerance."""
    if make is _le:
        incs = [Increment(label="load")]
    else:  # DC: pressures scaled by factors, two increments (tangent updates in between)
        incs = [Increment(label="a"), Increment(activate=[], label="b")]
    settings = im.ImplicitSettings(rtol=1e-10)
    st_a, mode_a, _ = _solve(make, False, incs, settings)
    st_m, mode_m, stats = _solve(make, True, incs, settings)
    assert (mode_a, mode_m) == ("assembled", "matrix-free")
    assert stats.iterations > stats.solves  # a Krylov solve, not a direct one
    scale = np.max(np.abs(st_a.u))
    assert scale > 0 and np.all(st_m.u[~st_m.active] == 0.0)
    # DC: the tangent follows the trapezoidal predictor, solved to predictor_rtol 1e-4 with
    # another preconditioner on each path, so the answers agree to the equilibrium tolerance
    # (tol 1e-5), not to rtol (measured 3.8e-6 with the multigrid against the LU)
    lim = 1e-6 if make is _le else 1e-5
    assert np.max(np.abs(st_m.u - st_a.u)) <= lim * scale
    assert np.max(np.abs(st_m.stress - st_a.stress)) <= lim * np.max(np.abs(st_a.stress))


def test_path_chosen_by_estimated_memory():
    st, _ = _le()
    est = im.assembled_bytes(st)
    # the estimate from sampled rows is the full pattern's count (a uniform box: within the
    # surface rows' spread, 20 %), times the documented bytes per block
    pat = im.stiffness_pattern(st)
    exact = pat.cols.size * 9 * (8 + np.dtype(index_dtype()).itemsize) * 2.1
    assert 0.8 * exact < est < 1.2 * exact
    for above, mode in ((0.5 * est, "matrix-free"), (2.0 * est, "assembled")):
        system = im.LinearSystem(im.LinearSystemSettings(matrix_free_above_bytes=above))
        system.assemble(st, im.solver_fixed(st))
        assert system.mode == mode
        system.close()
