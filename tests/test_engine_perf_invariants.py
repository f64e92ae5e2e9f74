"""The explicit step's geometry table computes exactly what one row per bond does.

The step's kernels read the bond geometry from a table of its distinct rows
(State.geometry_codes: 9 rows on a regular lattice, uint8 codes) and fall back to one row per
bond for a general geometry. Both are the same arithmetic on the same values, so the
comparisons here are bit for bit (np.array_equal), not within a tolerance; so is the time-step
check's one-pass kernel (kernels.min_mass_stiffness_ratio) against the per-particle formula."""

import numpy as np
import pytest

from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.operations import particle_stiffness
from dlsm.bonds import BOND_ACTIVE, BOND_BROKEN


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
    live = np.flatnonzero(st.bond_state == BOND_ACTIVE)
    st.bond_state[rng.choice(live, 40, replace=False)] = BOND_BROKEN
    st.refresh_geometry()
    st.v[active] = rng.normal(scale=1e-3, size=(int(active.sum()), 3))
    st.u[active] = rng.normal(scale=1e-7, size=(int(active.sum()), 3))
    live = st.bond_state == BOND_ACTIVE
    st.bforce[live] = rng.normal(scale=1.0, size=(int(live.sum()), 4))
    st.fext[:] = rng.normal(scale=0.1, size=st.fext.shape)
    st.dof_fixed[:7] = True
    st.dof_fixed[7:12, 1] = True
    ex.set_time_step(st)
    return st


FIELDS = ("u", "v", "force", "stress", "strain", "E_t", "nu_t", "kn_p", "ks_p", "bforce",
          "bond_state", "surface_stress")


def per_bond_rows(monkeypatch):
    """Make the lattices built next hold one geometry row per bond (a table of no rows)."""
    import dlsm.lattice

    monkeypatch.setattr(dlsm.lattice, "GEOMETRY_TABLE_MAX_ROWS", 0)


@pytest.mark.parametrize("material,fracture,shape", [
    (ElasticMaterial(1e8, 0.2), False, (6, 5, 4)),
    (ElasticMaterial(1e8, 0.2), True, (6, 5, 4)),
    (DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.25)), False, (6, 5, 4)),
    # 5440 particles: parallel (parallel_min_particles = 0) over a lattice of many rows
    (DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.25)), False, (20, 17, 16)),
    (ElasticMaterial(1e8, 0.2), True, (20, 17, 16)),
], ids=["elastic", "elastic-fracture", "duncan-chang", "dc-5440", "fracture-5440"])
def test_table_step_is_bit_identical_to_one_row_per_bond(material, fracture, shape, monkeypatch):
    a = rough_state(material, fracture, shape)
    ex.advance(a, 6)
    assert a.geometry_codes()[0].shape[0] == 9  # the table path ran
    per_bond_rows(monkeypatch)
    b = rough_state(material, fracture, shape)
    ex.advance(b, 6)
    assert b.geometry_codes()[0].shape[0] == b.n_bonds  # the per-bond path ran
    if fracture:
        assert a.n_broken() > 40  # breakage took part (40 broken by hand)
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_geometry_table_of_a_regular_lattice_and_of_a_general_one():
    st = rough_state(ElasticMaterial(1e8, 0.2))
    btab, bcode, ctab, ccode = st.geometry_codes()
    assert btab.shape == (9, 4) and bcode.dtype == np.uint8  # the 9 stencil directions
    geo = np.column_stack([st.lattice.n0, st.lattice.l0])  # the lattice's n0 and l0
    assert np.array_equal(btab[bcode].view(np.uint64), geo.view(np.uint64))

    def entry_rows(st):
        """(s n, s l0) of every CSR entry (s = +1 at the bond's i end), zeros where the bond is
        not active: the entry geometry from its definition."""
        rows = np.repeat(np.arange(st.n_particles), np.diff(st.nbr_ptr))
        sign = np.where(st.nbr_idx > rows, 1.0, -1.0)
        live = st.bond_state[st.nbr_bond] == BOND_ACTIVE
        return np.where(live[:, None], sign[:, None] * geo[st.nbr_bond], 0.0)

    live = np.repeat(st.bond_state[st.nbr_bond] == BOND_ACTIVE, 4).reshape(-1, 4)
    assert np.array_equal(np.where(live, ctab[ccode], 0.0), entry_rows(st))
    # the live codes the gathers use: dead entries on the zero row, also after more bonds
    # break (refresh_geometry updates them in place)
    lc, _ = st.entry_geometry()
    assert np.array_equal(ctab[lc], entry_rows(st))
    st.bond_state[np.flatnonzero(st.bond_state == BOND_ACTIVE)[::7]] = BOND_BROKEN
    st.refresh_geometry()
    assert st.entry_geometry()[0] is lc and np.array_equal(ctab[lc], entry_rows(st))
    # a geometry with more distinct rows than a table holds: every bond its own row
    a = rough_state(ElasticMaterial(1e8, 0.2))
    jitter = 1.0 + 1e-9 * np.random.default_rng(0).uniform(size=a.n_bonds)
    a.lattice.l0 = a.lattice.l0 * jitter  # the lattice's geometry made again
    a.refresh_geometry()
    ex.set_time_step(a)
    btab, bcode, _, _ = a.geometry_codes()
    assert btab.shape[0] == a.n_bonds and a.lattice.geometry()[1] is None
    rows = np.column_stack([a.lattice.n0, a.lattice.l0])
    assert np.array_equal(btab[bcode].view(np.uint64), rows.view(np.uint64))


def test_critical_step_equals_the_per_particle_formula():
    st = rough_state(DCMaterial(TABLE1["II"], DCSettings(nu_cap=0.25)))
    K = particle_stiffness(st)
    ok = st.active & (K > 0)
    assert ex.critical_dt(st) == np.min(np.sqrt(st.m_inert[ok] / K[ok]))
    moving = ok & ~np.all(st.dof_fixed, axis=1)
    assert ex.moving_critical_dt(st) == np.min(np.sqrt(st.m_inert[moving] / K[moving]))
    assert ex.moving_critical_dt(st) >= ex.critical_dt(st)  # a subset's minimum
