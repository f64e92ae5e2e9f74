"""The explicit step's fast paths compute exactly what the reference kernels do.

The step runs on a geometry table (State.geometry_codes, kernels.*_coded) instead of the
per-bond / per-CSR-entry float rows, and the time-step check on one parallel pass
(kernels.min_mass_stiffness_ratio). Both are rewrites of the same arithmetic on the same
values, so the comparisons here are bit for bit (np.array_equal), not within a tolerance."""

import numpy as np
import pytest

from dlsm import kernels
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import explicit as ex
from dlsm.state import DCMaterial, ElasticMaterial, EngineSettings, new_state


def rough_state(material, fracture=False, shape=(6, 5, 4)):
    """A box with its top layer unplaced, 40 bonds broken, live velocities and bond forces,
    stiffness contrast and a few restrained particles."""
    lat = cubic_box_lattice(shape, 1.0e-3)
    active = lat.x0[:, 2] < lat.x0[:, 2].max() - 1e-9
    st = new_state(lat, material, 2000.0,
                   EngineSettings(fracture=fracture, un_star_m=2e-7 if fracture else None,
                                  parallel_min_particles=0), active=active)
    rng = np.random.default_rng(3)
    st.kn_p *= rng.uniform(0.5, 2.0, st.n_particles)
    st.ks_p *= rng.uniform(0.5, 2.0, st.n_particles)
    live = np.flatnonzero(st.bond_state == kernels.BOND_ACTIVE)
    st.bond_state[rng.choice(live, 40, replace=False)] = kernels.BOND_BROKEN
    st.refresh_geometry()
    st.v[active] = rng.normal(scale=1e-3, size=(int(active.sum()), 3))
    st.u[active] = rng.normal(scale=1e-7, size=(int(active.sum()), 3))
    live = st.bond_state == kernels.BOND_ACTIVE
    st.bforce[live] = rng.normal(scale=1.0, size=(int(live.sum()), 4))
    st.fext[:] = rng.normal(scale=0.1, size=st.fext.shape)
    st.dof_fixed[:7] = True
    st.dof_fixed[7:12, 1] = True
    ex.set_time_step(st)
    return st


def reference_steps(st, n):
    """The explicit step on the reference kernels (bgeo rows, cgeo rows)."""
    s = st.settings
    for k in range(n):
        kernels.local_strain(st.nbr_ptr, st.nbr_idx, st.cgeo, st.v, st.ainv, st.strain)
        kernels.surface_stress_update(st.surface_idx, st.surface_normal, st.surface_shear,
                                      st.active, st.kn_p, st.ks_p, st.strain, st.dt, True,
                                      st.surface_stress)
        nb = kernels.bond_forces(st.bond_i, st.bond_j, st.bgeo, st.bond_state, st.v, st.strain,
                                 st.kn_p, st.ks_p, st.bforce, st.dt, True, s.fracture, st.u,
                                 st.un_ref, st.un_star, st.just_broken)
        if nb:
            st.refresh_geometry()
        kernels.particle_update(
            st.nbr_ptr, st.nbr_bond, st.cgeo, st.bforce, st.fext, st.volume, st.active,
            st.dof_fixed, st.v_presc, st.m_inert, s.chi, st.dt, st.v, st.u, st.force, st.stress,
            st.surface_stress, True, st.is_dc, True, st.packed, float(st.alpha3d), st.E_t,
            st.nu_t, st.kn_p, st.ks_p, st.dc_flags)
        st.steps += 1
        st.time += st.dt


FIELDS = ("u", "v", "force", "stress", "strain", "E_t", "nu_t", "kn_p", "ks_p", "bforce",
          "bond_state", "surface_stress")


@pytest.mark.parametrize("material,fracture,shape", [
    (ElasticMaterial(1e8, 0.2), False, (6, 5, 4)),
    (ElasticMaterial(1e8, 0.2), True, (6, 5, 4)),
    (DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.25)), False, (6, 5, 4)),
    # 5440 particles: parallel (parallel_min_particles = 0) over a lattice of many rows
    (DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.25)), False, (20, 17, 16)),
    (ElasticMaterial(1e8, 0.2), True, (20, 17, 16)),
], ids=["elastic", "elastic-fracture", "duncan-chang", "dc-5440", "fracture-5440"])
def test_coded_step_is_bit_identical_to_the_reference_kernels(material, fracture, shape):
    a = rough_state(material, fracture, shape)
    b = rough_state(material, fracture, shape)
    ex.advance(a, 6)
    reference_steps(b, 6)
    if fracture:
        assert a.n_broken() > 40  # breakage took part (40 broken by hand)
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_geometry_table_of_a_regular_lattice_and_of_a_general_one():
    st = rough_state(ElasticMaterial(1e8, 0.2))
    btab, bcode, ctab, ccode = st.geometry_codes()
    assert btab.shape == (9, 4) and bcode.dtype == np.uint8  # the 9 stencil directions
    assert np.array_equal(btab[bcode].view(np.uint64), st.bgeo.view(np.uint64))
    live = np.repeat(st.bond_state[st.nbr_bond] == kernels.BOND_ACTIVE, 4).reshape(-1, 4)
    assert np.array_equal(np.where(live, ctab[ccode], 0.0), st.cgeo)
    # a geometry with more distinct rows than a table holds: every bond its own row, and the
    # step still equals the reference
    a = rough_state(ElasticMaterial(1e8, 0.2))
    b = rough_state(ElasticMaterial(1e8, 0.2))
    jitter = 1.0 + 1e-9 * np.random.default_rng(0).uniform(size=a.n_bonds)
    for s in (a, b):
        s.bgeo[:, 3] *= jitter
        s.refresh_geometry()
        ex.set_time_step(s)
    btab, bcode, _, _ = a.geometry_codes()
    assert btab.shape[0] == a.n_bonds
    ex.advance(a, 4)
    reference_steps(b, 4)
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_critical_step_equals_the_per_particle_formula():
    st = rough_state(DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.25)))
    K = ex.particle_stiffness(st)
    ok = st.active & (K > 0)
    assert ex.critical_dt(st) == np.min(np.sqrt(st.m_inert[ok] / K[ok]))
    moving = ok & ~np.all(st.dof_fixed, axis=1)
    assert ex.moving_critical_dt(st) == np.min(np.sqrt(st.m_inert[moving] / K[moving]))
    assert ex.moving_critical_dt(st) >= ex.critical_dt(st)  # a subset's minimum
