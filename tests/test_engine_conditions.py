"""Loads, restraints, staged construction and the quasi-static driver's bookkeeping."""

import json

import numpy as np
import pytest

from dlsm import io
from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.lattice import cubic_box_lattice
from dlsm.solvers import explicit as ex
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import ElasticMaterial
from dlsm.solvers.run import Increment

RHO = 2000.0
G = 9.81


def column():
    lat = cubic_box_lattice((4, 4, 8), 0.5)
    z = lat.x0[:, 2]
    lat.sets["layer_1"] = np.nonzero(z < 2.0)[0]
    lat.sets["layer_2"] = np.nonzero(z >= 2.0)[0]
    active = np.zeros(lat.n_particles, dtype=bool)
    st = new_state(lat, ElasticMaterial(5e7, 0.25), RHO, EngineSettings(), active=active)
    c = Conditions(lat)
    c.fix("z0")
    c.gravity(G)
    return lat, st, c


def test_pressure_forces_sum_to_p_times_area_pointing_inward():
    lat = cubic_box_lattice((3, 4, 5), 0.1)
    c = Conditions(lat)
    c.pressure("x1", 2.0e5)
    f = c.external_force(np.ones(lat.n_particles), np.ones(lat.n_particles, bool))
    assert f.sum(axis=0) == pytest.approx([-2.0e5 * 0.4 * 0.5, 0.0, 0.0], rel=1e-12)
    assert np.all(f[lat.sets["x1"], 0] < 0)


def test_staged_construction_counts_displacement_from_placement_and_balances_weight():
    lat, st, c = column()
    qs = ex.QuasiStaticSettings(tol=1e-5, max_steps=20000)
    h1 = ex.quasi_static(st, c, [Increment(activate=["layer_1"], label="layer 1")], qs,
                         measure_sets=["z0"], progress=False)
    w1 = RHO * lat.volume[lat.sets["layer_1"]].sum() * G
    # support reaction = weight of what is built, to the relaxation tolerance (1e-5 of the forces)
    assert h1.reaction["z0"][-1][2] == pytest.approx(w1, rel=1e-3)
    assert np.all(st.u[lat.sets["layer_2"]] == 0) and not st.active[lat.sets["layer_2"]].any()
    u_top_1 = st.u[lat.sets["layer_1"], 2].min()
    h2 = ex.quasi_static(st, c, [Increment(activate=["layer_2"], label="layer 2")], qs,
                         measure_sets=["z0"], progress=False)
    w = RHO * lat.volume.sum() * G
    assert h2.reaction["z0"][-1][2] == pytest.approx(w, rel=1e-3)
    assert all(h1.converged + h2.converged)
    # layer 1 settles further under layer 2; layer 2's displacements count from its placement
    # (it does not inherit the settlement of layer 1 before it was built), so the staged top
    # settles less than the top of a column built at once
    assert st.u[lat.sets["layer_1"], 2].min() < u_top_1
    top = lat.sets["z1"]
    built_at_once = new_state(lat, ElasticMaterial(5e7, 0.25), RHO, EngineSettings())
    ex.quasi_static(built_at_once, c, [Increment()], qs, progress=False)
    assert st.u[top, 2].mean() > built_at_once.u[top, 2].mean()  # less settlement (negative u)
    # linear elasticity: layer 1's final displacements do not depend on the staging (its own
    # weight plus layer 2's, both counted from its placement); relaxation tolerance 1e-5
    x1_top = lat.sets["layer_1"][np.isclose(lat.x0[lat.sets["layer_1"], 2], 1.75)]
    assert st.u[x1_top, 2].mean() == pytest.approx(built_at_once.u[x1_top, 2].mean(), rel=2e-3)


def test_pseudo_static_acceleration_gives_lambda_times_weight_base_shear():
    lat = cubic_box_lattice((4, 4, 4), 0.5)
    st = new_state(lat, ElasticMaterial(5e7, 0.25), RHO, EngineSettings())
    c = Conditions(lat)
    c.fix("z0")
    c.gravity(G)
    c.pseudo_static(0.2, axis=0)
    hist = ex.quasi_static(st, c, [Increment()], ex.QuasiStaticSettings(tol=1e-5),
                           measure_sets=["z0"], progress=False)
    w = RHO * lat.volume.sum() * G
    assert hist.reaction["z0"][-1] == pytest.approx([-0.2 * w, 0.0, w], rel=1e-3, abs=1e-6 * w)
    assert hist.mass_scaling[-1][1] > 1.0  # mass scaling is applied and reported


def test_step_cap_is_reported_not_silent(capsys):
    lat = cubic_box_lattice((4, 4, 4), 0.5)
    st = new_state(lat, ElasticMaterial(5e7, 0.25), RHO, EngineSettings())
    c = Conditions(lat)
    c.fix("z0")
    c.gravity(G)
    hist = ex.quasi_static(st, c, [Increment()], ex.QuasiStaticSettings(tol=1e-12, max_steps=100),
                           progress=False)
    assert hist.converged == [False]
    assert "step cap" in capsys.readouterr().err


def test_bad_names_raise_input_error():
    lat = cubic_box_lattice((2, 2, 2), 1.0)
    c = Conditions(lat)
    with pytest.raises(InputError, match="no particle set 'nope'"):
        c.fix("nope")
    st = new_state(lat, ElasticMaterial(1e6, 0.2), 1.0)
    with pytest.raises(InputError, match="no load named"):
        ex.quasi_static(st, c, [Increment(factors={"ghost": 1.0})], progress=False)
    with pytest.raises(InputError):
        ElasticMaterial(1e6, 0.5)


def test_snapshot_and_summary_round_trip(tmp_path):
    import meshio

    lat = cubic_box_lattice((3, 2, 2), 0.01)
    st = new_state(lat, ElasticMaterial(1e7, 0.2), 1000.0, EngineSettings(fracture=True, un_star_m=1e-9))
    c = Conditions(lat)
    c.fix("x0")
    c.displacement_control("pull", "x1", 0)
    hist = ex.quasi_static(st, c, [Increment(displacements_m={"pull": 1e-6})],
                           ex.QuasiStaticSettings(max_steps=200), measure_sets=["x1"], progress=False)
    assert st.n_broken() > 0
    path = io.write_snapshot(tmp_path / "snap.vtu", st)
    m = meshio.read(path)
    assert np.allclose(m.points, lat.x0 + st.u)
    assert np.allclose(m.point_data["displacement"], st.u)
    lines = [cb.data for cb in m.cells if cb.type == "line"]
    assert lines and len(lines[0]) == st.n_broken()
    s = io.write_summary(tmp_path / "run.json", io.run_summary(st, hist))
    d = json.loads(s.read_text())
    assert d["broken_bonds"] == st.n_broken() and d["history"]["converged"] == hist.converged
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind
