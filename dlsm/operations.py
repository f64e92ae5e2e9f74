"""The engine's named operations on a :class:`dlsm.state.State`: the only callers of the step
kernels (:mod:`dlsm.kernels.step`), used by the explicit and the implicit solver alike.

- :func:`explicit_step`: one step of Eqs. 11-25 (strain rate, bond forces with breakage,
  force sum, fabric stress, DC update, integration);
- :func:`add_increment`: the bond forces of a displacement increment (the implicit twin of a
  step's force update, F += k du);
- :func:`update_stress_and_tangent`: force sum, fabric stress (Eq. 24) and, for Duncan-Chang,
  E_t, nu_t and the spring constants per particle, without motion;
- :func:`internal_force`: the total-form force of a displacement field with the current
  stiffnesses (the linear operator -K u the implicit solver's K is the Jacobian of);
- :func:`unbalanced_ratio`, energies, and :func:`dense_stiffness` (small lattices);
- the passes these are made of (:func:`local_strain`, :func:`surface_pass`,
  :func:`volumetric_pass`, :func:`bond_pass`, :func:`particle_pass`), each one kernel call,
  public for the per-pass benchmark (benchmarks/bench_kernels.py).

SI units, tension positive (see :mod:`dlsm.kernels`).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from dlsm.kernels import diagnostics, step
from dlsm.surface import surface_tangent

if TYPE_CHECKING:
    from dlsm.state import State


@contextmanager
def threads_for(st: State):
    """One numba thread for lattices below EngineSettings.parallel_min_particles (results are
    identical for any thread count), the caller's setting otherwise; restored on exit."""
    threads = numba.get_num_threads()
    if st.n_particles < st.settings.parallel_min_particles:
        numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)


def particle_pass(st: State, bforce: np.ndarray, fext: np.ndarray, force: np.ndarray,
                  stress: np.ndarray, surface: np.ndarray, pvol: np.ndarray, vscale: np.ndarray, *,
                  do_stress: bool, do_dc: bool, do_integrate: bool, chi: float = 0.0,
                  dt: float = 0.0, cell_p: np.ndarray | None = None) -> None:
    """The per-particle pass (kernels.step.particle_update) over the live entry geometry:
    force = fext + bond forces (+ the volumetric energy's force from ``pvol``); with do_stress
    the fabric stress (+ surface share, + pvol), with do_dc the DC update of E_t, nu_t, k_n,
    k_s, K_v, with do_integrate Eqs. 21-23 on st.v and st.u. A node lattice's volumetric force
    comes from its cubes' ``cell_p`` (default st.cell_p), and pvol is their mean per particle."""
    ccode, ctab = st.entry_geometry()
    vforce = volumetric_force_pass(st, pvol, vscale, cell_p)
    step.particle_update(
        st.nbr_ptr, st.nbr_idx, st.nbr_bond, ccode, ctab, bforce, fext, st.volume, st.active,
        st.dof_fixed, st.v_presc, st.m_inert, chi, dt, st.v, st.u, force, stress, surface,
        do_stress, do_dc, do_integrate, st.packed, st.zone, float(st.alpha3d), st.E_t, st.nu_t, st.kn_p,
        st.ks_p, st.dc_flags, st.volumetric, vforce, pvol, st.kv_p)
    if do_dc and st.is_dc:
        surface_tangent(st)  # a surface particle's tangent from its interior neighbours
        if st.volumetric:
            st.kv_p[st.cracked] = 0.0  # a cracked particle's volumetric energy stays released


def volumetric_force_pass(st: State, pvol: np.ndarray, vscale: np.ndarray,
                          cell_p: np.ndarray | None = None) -> np.ndarray:
    """The volumetric energy's force on each particle (N, into the state's scratch, returned):
    from the cubes' ``cell_p`` (default st.cell_p) on a node lattice, pvol then their mean per
    particle, or from each particle's ``pvol``; vscale its terms' 1-norm sum. Nothing where
    the state is not volumetric (the scratch is then (0, 3))."""
    tens, vforce = st.volumetric_work()
    if st.volumetric and st.cubes:
        step.cube_force(st.lattice.pcell, st.cell_alive, st.lattice.cell_fraction,
                        st.cell_p if cell_p is None else cell_p, float(st.lattice.spacing), vforce,
                        vscale, pvol)
    elif st.volumetric:
        ccode, ctab = st.entry_geometry()
        step.volumetric_force(st.nbr_ptr, st.nbr_idx, st.nbr_bond, ccode, ctab, st.bond_w, st.ainv,
                              st.volume, pvol, tens, vforce, vscale)
    return vforce


def bond_pass(st: State, field: np.ndarray, strain: np.ndarray, bforce: np.ndarray,
              scale: float, incremental: bool, fracture: bool, just_broken: np.ndarray) -> int:
    """Bond forces (kernels.step.bond_forces) from ``field`` and the local ``strain``;
    returns the number of bonds that broke."""
    bcode, btab = st.bond_geometry()
    return step.bond_forces(st.bond_i, st.bond_j, bcode, btab, st.bond_state, field, strain,
                            st.kn_p, st.ks_p, st.bond_w, bforce, scale, incremental, fracture, st.u,
                            st.un_ref, st.un_star, just_broken)


def local_strain(st: State, field: np.ndarray, out: np.ndarray) -> np.ndarray:
    """out = the least-squares local strain of ``field`` (velocity: strain rate, 1/s;
    displacement: strain) per particle over its active bonds, each weighted by the bond's
    weight (Eqs. 18-19), tension +."""
    ccode, ctab = st.entry_geometry()
    step.local_strain(st.nbr_ptr, st.nbr_idx, st.nbr_bond, ccode, ctab, st.bond_w, field, st.ainv,
                      out)
    return out


def surface_pass(st: State, strain: np.ndarray, scale: float, incremental: bool,
                 surface: np.ndarray) -> None:
    """The surface particles' stress share (dlsm.surface)."""
    t = st.surface
    step.surface_stress_update(t.code, t.a, t.b, st.active, st.kn_p, st.ks_p, strain, scale,
                               incremental, surface)


def volumetric_pass(st: State, field: np.ndarray, strain: np.ndarray, scale: float,
                    incremental: bool, pvol: np.ndarray, cell_p: np.ndarray) -> None:
    """P (+)= K_v eps_v (the volumetric model only): per particle from its least-squares
    ``strain``, or per cube of a node lattice from the cube's divergence of ``field``
    (into ``cell_p``; particle_pass then takes the particles' mean)."""
    if st.volumetric and st.cubes:
        step.cube_pressure(st.lattice.cells, st.cell_alive, st.kv_p, field,
                           float(st.lattice.spacing), scale, incremental, cell_p)
    elif st.volumetric:
        step.volumetric_stress(strain, st.kv_p, st.active, scale, incremental, pvol)


def explicit_step(st: State, do_dc: bool, do_stress: bool) -> int:
    """One explicit step with dt = st.dt: local strain rate (or strain, total form), bond forces
    F += k v dt (Eqs. 11, 15-20) with breakage if fracture is on, then per particle the force
    sum, stress (if do_stress or do_dc), DC update (if do_dc) and v, u (Eqs. 21-23). Returns the
    number of bonds that broke (their particles' geometry is refreshed at once)."""
    inc = st.settings.form == "incremental"
    field = st.v if inc else st.u
    scale = st.dt if inc else 1.0
    local_strain(st, field, st.strain)
    surface_pass(st, st.strain, scale, inc, st.surface_stress)
    volumetric_pass(st, field, st.strain, scale, inc, st.pvol, st.cell_p)  # Eq. 11's increment, for P
    broken = bond_pass(st, field, st.strain, st.bforce, scale, inc, st.settings.fracture,
                       st.just_broken)
    if broken:
        release_broken(st)
    particle_pass(st, st.bforce, st.fext, st.force, st.stress, st.surface_stress, st.pvol,
                  st.vscale, do_stress=do_stress or do_dc, do_dc=do_dc, do_integrate=True,
                  chi=st.settings.chi, dt=st.dt)
    st.steps += 1
    st.time += st.dt
    return broken


def release_broken(st: State) -> None:
    """After bonds broke (just_broken == 1): the particles' geometry refreshed, and the
    volumetric energy of each particle that lost a bond released for good (P = 0, K_v = 0),
    as a broken bond releases its own springs. A cracked particle's least-squares strain then
    rests on the bonds of one side of the crack, and a volumetric stress there would bridge the
    crack: the halves of a parted bar stayed joined by particles in volumetric tension whose
    bonds were all in compression. The bonds are then marked processed (just_broken = 2)."""
    new = np.nonzero(st.just_broken == 1)[0]
    st.just_broken[new] = 2
    st.refresh_geometry()
    if st.volumetric:
        st.pvol[st.cracked] = 0.0
        st.kv_p[st.cracked] = 0.0
        st.cell_p[~st.cell_alive] = 0.0


def add_increment(st: State, du: np.ndarray) -> None:
    """Move the particles by ``du`` (N, 3), m, and add the bond forces it makes with the current
    tangent stiffnesses, F += k du (Eqs. 11, 17; no breakage check), and its surface stress
    share; the force sum and stress are left to :func:`update_stress_and_tangent`. st.strain
    then holds the increment's local strain (an implicit run's counterpart of the explicit
    step's strain rate)."""
    st.u += du
    strain = local_strain(st, du, st.strain)
    surface_pass(st, strain, 1.0, True, st.surface_stress)
    volumetric_pass(st, du, strain, 1.0, True, st.pvol, st.cell_p)
    bond_pass(st, du, strain, st.bforce, 1.0, True, False, st.just_broken)


def update_stress_and_tangent(st: State, dc: bool) -> None:
    """force = f_ext + bond forces and the fabric stress (Eq. 24) of the current bond forces;
    with ``dc`` also E_t, nu_t, k_n, k_s per placed particle (Eqs. 2-10, 12, 20). No motion."""
    particle_pass(st, st.bforce, st.fext, st.force, st.stress, st.surface_stress, st.pvol,
                  st.vscale, do_stress=True, do_dc=dc, do_integrate=False)
    if dc:
        st.layout.sync(st)  # a distributed state: the owners' new tangent to the ghosts


@dataclass
class ForceWork:
    """Scratch arrays of :func:`internal_force` (reused between calls of one lattice)."""

    strain: np.ndarray
    force: np.ndarray
    pvol: np.ndarray
    cell_p: np.ndarray
    vscale: np.ndarray

    @classmethod
    def for_state(cls, st: State, strain: np.ndarray | None = None) -> "ForceWork":
        """New scratch for ``st`` (``strain``: an (N, 6) array to use as the strain's)."""
        N = st.n_particles
        return cls(strain=np.zeros_like(st.strain) if strain is None else strain,
                   force=np.zeros((N, 3)), pvol=np.zeros(N), cell_p=np.zeros_like(st.cell_p),
                   vscale=np.zeros(N))


def internal_force(st: State, u: np.ndarray, work: ForceWork | None = None) -> np.ndarray:
    """(N, 3) bond force sum (N) of a displacement field u (m) in the total form with the
    state's current stiffnesses: F_int(u) = -K u, linear in u (Eqs. 11, 17-20), each bond's
    force computed where it is gathered (kernels.step.gathered_force: the explicit step's bond
    force, without a (B, 4) copy). The state is untouched; the result lives in ``work.force``
    (a new ForceWork if None)."""
    w = ForceWork.for_state(st) if work is None else work
    u = np.ascontiguousarray(u, dtype=float)
    local_strain(st, u, w.strain)
    volumetric_pass(st, u, w.strain, 1.0, False, w.pvol, w.cell_p)
    vforce = volumetric_force_pass(st, w.pvol, w.vscale, w.cell_p)
    ccode, ctab = st.entry_geometry()
    bcode, btab = st.bond_geometry()
    step.gathered_force(st.nbr_ptr, st.nbr_idx, st.nbr_bond, ccode, ctab, st.bond_i, st.bond_j,
                        bcode, btab, u, w.strain, st.kn_p, st.ks_p, st.bond_w, st.volumetric,
                        vforce, w.force)
    return w.force


def dense_stiffness(st: State) -> np.ndarray:
    """Dense (3N, 3N) linearised stiffness K = -dF_int/du (N/m) by probing unit displacements:
    small lattices only (stability analysis). Not symmetric (the shear term)."""
    N = st.n_particles
    K = np.zeros((3 * N, 3 * N))
    e = np.zeros((N, 3))
    work = ForceWork.for_state(st)
    with threads_for(st):
        for k in range(3 * N):
            e.flat[k] = 1.0
            K[:, k] = -internal_force(st, e, work).ravel()
            e.flat[k] = 0.0
    return K


# --------------------------------------------------------------------------------------------
# diagnostics
# --------------------------------------------------------------------------------------------
def volumetric_stiffness(st: State) -> np.ndarray:
    """(N,) the volumetric energy's share of each particle's stiffness bound (N/m, Gershgorin:
    kernels.diagnostics.volumetric_stiffness); zeros for a state without the term."""
    out = np.zeros(st.n_particles)
    if st.volumetric and st.cubes:
        lat = st.lattice
        diagnostics.cube_stiffness(lat.pcell, st.cell_alive, lat.cell_fraction, lat.cells,
                                   st.kv_p, float(lat.spacing), out)
    elif st.volumetric:
        ccode, ctab = st.entry_geometry()
        diagnostics.volumetric_stiffness(st.nbr_ptr, st.nbr_idx, st.nbr_bond, ccode, ctab,
                                         st.bond_w, st.ainv, st.volume, st.kv_p,
                                         np.empty(st.n_particles), out)
    return out


def particle_stiffness(st: State) -> np.ndarray:
    """(N,) sum over each particle's active bonds of k_n + |k_s| plus its volumetric share
    (N/m): the stiffness bound of the critical step (and the inertial mass of a mass-scaled
    run)."""
    out = np.zeros(st.n_particles)
    diagnostics.particle_stiffness(st.nbr_ptr, st.nbr_bond, st.bond_state, st.bond_i,
                                   st.bond_j, st.kn_p, st.ks_p, st.bond_w, volumetric_stiffness(st),
                                   st.volumetric, out)
    return out


def min_mass_stiffness_ratio(st: State, moving_only: bool) -> float:
    """min over placed particles with bonds (and, if moving_only, a free component) of
    m_inert / K_i (s^2), K_i as :func:`particle_stiffness`; inf if there is none."""
    return float(diagnostics.min_mass_stiffness_ratio(
        st.nbr_ptr, st.nbr_idx, st.nbr_bond, st.bond_state, st.kn_p, st.ks_p, st.bond_w,
        volumetric_stiffness(st), st.volumetric, st.m_inert, st.active, st.dof_fixed,
        moving_only))


def unbalanced_sums(st: State) -> tuple[float, float]:
    """(sum over free DOFs of |net force|, sum over placed particles of (|f_b|_1 of their bonds
    + |f_ext|_1)), N (kernels.diagnostics.unbalanced_sums; a distributed state: over its owned
    particles, summed over the ranks)."""
    own = st.layout.owned
    active = st.active if own is None else st.active & own
    num, den = diagnostics.unbalanced_sums(st.nbr_ptr, st.nbr_bond, st.bforce, st.fext, st.force,
                                           st.dof_fixed, active, st.vscale, st.volumetric)
    return st.layout.sum(num), st.layout.sum(den)


def unbalanced_ratio(st: State) -> float:
    """The unbalanced-force ratio of :func:`unbalanced_sums`: 0 at static equilibrium, O(1)
    far from it."""
    return ratio_of(*unbalanced_sums(st))


def ratio_of(num: float, den: float) -> float:
    """num / den of the unbalanced-force sums: 0 when both vanish, inf for a force on nothing."""
    if den == 0.0:
        return 0.0 if num == 0.0 else float(np.inf)
    return float(num / den)


def kinetic_energy(st: State, v: np.ndarray | None = None) -> float:
    """sum 1/2 m_inert |v|^2 (J) of ``v`` (default st.v)."""
    return float(diagnostics.kinetic_energy(st.m_inert, st.v if v is None else v))


def stored_energy(st: State) -> float:
    """Bond energy sum F_n^2/(2k_n) + |F_s|^2/(2k_s) plus the volumetric energy
    sum V' P^2/(2 K_v) (J), for constant stiffnesses."""
    e = float(diagnostics.bond_energy(st.bond_i, st.bond_j, st.bond_state, st.kn_p, st.ks_p,
                                      st.bond_w, st.bforce))
    if st.volumetric and st.cubes:
        e += float(diagnostics.cube_energy(st.lattice.cells, st.cell_alive,
                                           st.lattice.cell_fraction, st.kv_p, st.cell_p,
                                           float(st.lattice.spacing)))
    elif st.volumetric:
        e += float(diagnostics.volumetric_energy(st.volume, st.kv_p, st.pvol, st.active))
    return e


def momentum(st: State) -> np.ndarray:
    """sum m_inert v (kg m/s)."""
    return diagnostics.momentum(st.m_inert, st.v)


def principal_stresses_kpa(st: State) -> tuple[np.ndarray, np.ndarray]:
    """(sigma1, sigma3) per particle, compression-positive kPa, of the fabric stress."""
    s1 = np.empty(st.n_particles)
    s3 = np.empty(st.n_particles)
    diagnostics.principal_stresses_kpa(st.stress, s1, s3)
    return s1, s3
