"""The fracture scenes (notched-tension, dam-seismic) at level "test", through the runner.

No FEM exists for fracture: the checks are the physics of the scenes (see each TOLERANCES), plus
where the broken bonds are: the notch's first broken bond at its tip, the crack in the notch plane.
"""

import csv
import json
import math

import numpy as np
import pytest

from verification.runner import run_scene


@pytest.fixture(scope="module")
def notched(tmp_path_factory):
    # the implicit solver: the same crack as the explicit one in half the time (the explicit
    # crack is tested on the bar, test_implicit_fracture, and runs in the verification suite)
    out = tmp_path_factory.mktemp("results")
    return run_scene("notched-tension", "test", data=None, options={}, solver="implicit",
                     results=out), out / "notched-tension" / "test"


@pytest.fixture(scope="module")
def dam(tmp_path_factory):
    """The dam-seismic scene, run once for all its tests, with its state made non-finite in the
    0.8 g stage's third relaxation chunk (bonds broke in the second): the verdict (gravity to
    0.5 g) is untouched, and the collapse's reporting of a diverged state is tested on it."""
    from dlsm.solvers import explicit as ex
    from verification.scenes import dam_seismic as ds

    real = ex.quasi_static
    calls = {"0.8": 0}

    def diverging(st, cond, incs, *a, **k):
        if incs[0].label == "lambda=0.8":
            calls["0.8"] += 1
            if calls["0.8"] == 3:
                st.u[:] = np.nan
                raise FloatingPointError("step 1, increment 1 'lambda=0.8': displacement of particle 0 is nan")
        return real(st, cond, incs, *a, **k)

    out = tmp_path_factory.mktemp("results")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ds.ex, "quasi_static", diverging)
        # the crest's motion alone must not end the stage before that third chunk: in a
        # collapse, the chunk at which it passes 2 % of H moves with the last bit of round-off
        mp.setattr(ds, "COLLAPSE_FRACTION", 1.0)
        res = run_scene("dam-seismic", "test", data=None, options={}, solver="explicit", results=out)
    return res, out / "dam-seismic" / "test"


def test_notched_tension_passes_its_physics_checks(notched):
    res, out = notched
    assert res.passed, {k: (res.metrics.get(k), ok) for k, ok in res.checks.items()}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passed"] is True
    m = res.metrics
    # the peak lies below the net-section strength (the notch concentrates stress) but above
    # the net section divided by the notch's concentration factor
    assert m["net_section_force_n"] / m["notch_kt"] <= m["peak_force_n"] <= 1.07 * m["net_section_force_n"]


def test_notched_tension_crack_runs_from_the_notch_tip(notched):
    res, out = notched
    m = res.metrics
    h = 0.005  # the test level's particle size
    assert m["broken_bonds"] > 0
    assert m["first_break_distance_h"] <= 1.5  # the first bond breaks at the notch tip
    with open(out / "broken_bonds.csv") as fh:
        pts = np.array([[float(r["x_m"]), float(r["y_m"])] for r in csv.DictReader(fh)])
    assert pts.shape[0] == m["broken_bonds"]
    # every broken bond lies in the notch band (notch 2h wide at x = 50 mm, +-1 cell) and in the
    # ligament (y above the notch tip at 10 mm, less half a cell)
    assert np.all(np.abs(pts[:, 0] - 0.05) <= 2 * h + 1e-9)
    assert np.all(pts[:, 1] >= 0.01 - 0.5 * h - 1e-9)
    # the force-displacement curve: rises, peaks, and falls to ~0 once the specimen has parted
    with open(out / "force_displacement.csv") as fh:
        f = np.array([float(r["force_n"]) for r in csv.DictReader(fh)])
    assert np.all(np.isfinite(f))
    k = int(np.argmax(f))
    assert 0 < k < f.size - 1
    assert np.all(np.diff(f[:k + 1]) > 0)
    assert abs(f[-1]) < 0.02 * f[k]


def test_dam_seismic_passes_its_physics_checks(dam):
    res, out = dam
    assert res.passed, {k: (res.metrics.get(k), ok) for k, ok in res.checks.items()}
    m = res.metrics
    assert m["gravity_broken_fraction"] == 0.0 and m["broken_bonds_0.2"] == 0
    # gravity settles the crest (downwards, by a finite, small amount against the 45 m height)
    assert 0.0 < m["gravity_crest_settlement_m"] < 0.01 * 45.0
    # the response grows with lambda: crest displacement strictly increases 0.2 -> 0.5
    assert m["crest_displacement_m_0.5"] > m["crest_displacement_m_0.2"]
    # nothing breaks before the last lambda (the one loading path stands for separate runs)
    assert m["broken_before_last_lambda"] == 0 == m["broken_bonds_0.5"]
    # why the heel does not crack at 0.5 g (the paper's does): nothing is stretched to u_n*, the
    # heel's bonds least of all (the base shear strains the row above the glued foundation), and
    # the section's own statics keep the heel in compression (W/B - 6M/B^2 > 0)
    assert m["heel_max_stretch_ratio_0.5"] < m["max_stretch_ratio_0.5"] < 1.0
    assert m["statics_heel_sigma_v_kpa_0.5"] > 0.0
    assert m["statics_heel_sigma_v_kpa_0.5"] < m["statics_heel_sigma_v_kpa_0.2"]
    # the summary's numbers are finite
    summary = json.loads((out / "summary.json").read_text())
    for k, v in summary["metrics"].items():
        if isinstance(v, float):
            assert math.isfinite(v), k
    with open(out / "stages.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["stage"] for r in rows][:3] == ["gravity", "lambda=0.2", "lambda=0.5"]
    assert all(r["converged"] == "1" for r in rows[:3])


def test_dam_seismic_reports_a_state_that_diverges_in_a_collapse_as_that_collapse(dam, tmp_path, monkeypatch):
    """A collapsing stage whose explicit state turns non-finite (the 0.5 m dam at full, 0.8 g)
    ends as a collapse reported from its last finite chunk; a non-finite state where nothing
    is collapsing stays an error."""
    from verification.scenes import dam_seismic as ds

    res, _ = dam
    m = res.metrics
    assert m["diverged_0.8"] and m["collapsed_0.8"] and not m["diverged_0.5"]
    assert res.passed  # the verdict is about gravity to 0.5 g; 0.8 g is reported
    assert math.isfinite(m["crest_displacement_m_0.8"]) and m["broken_bonds_0.8"] > m["broken_bonds_0.5"]
    assert any("diverged during the collapse" in n for n in res.notes)

    def diverging_at_rest(st, cond, incs, *a, **k):  # the gravity stage: nothing collapses
        raise FloatingPointError("step 1, increment 1 'gravity': displacement of particle 0 is nan")

    monkeypatch.setattr(ds.ex, "quasi_static", diverging_at_rest)
    with pytest.raises(FloatingPointError):
        run_scene("dam-seismic", "test", data=None, options={}, solver="explicit", results=tmp_path / "b")
