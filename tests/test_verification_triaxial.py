"""The triaxial and large-triaxial verification scenes at level "test" through the runner:
DLSM cubes against the material-point integration and the DC FEM, within the scenes' own
tolerances (each with its physical reason in the scene module), and the contract's curve file."""

import csv
import math

import pytest

from verification.runner import run_scene

HEADER = ["sigma3_kpa", "eps_axial", "q_kpa", "eps_vol"]


_RUNS: dict = {}


def _run(name, tmp_path_factory):
    """The scene's test-level run, once per session (shared by the fixtures below)."""
    if name not in _RUNS:
        results = tmp_path_factory.mktemp("results")
        res = run_scene(name, "test", data=None, options={}, solver="explicit", results=results)
        _RUNS[name] = (res, results / name / "test")
    return _RUNS[name]


@pytest.fixture(scope="module", params=["triaxial", "large-triaxial"])
def scene_run(request, tmp_path_factory):
    return _run(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def triaxial_run(tmp_path_factory):
    return _run("triaxial", tmp_path_factory)


@pytest.fixture(scope="module")
def large_run(tmp_path_factory):
    return _run("large-triaxial", tmp_path_factory)


def _read_curves(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], [[float(v) for v in r] for r in rows[1:]]


def test_scene_passes_its_tolerances(scene_run):
    res, _ = scene_run
    assert res.passed, {k: (res.metrics.get(k), t.limit) for k, t in res.tolerances.items()}


def test_curves_file_has_the_contract_header_and_finite_loading_curves(scene_run):
    res, out = scene_run
    assert (out / "summary.json").is_file()
    header, rows = _read_curves(out / "curves_dlsm.csv")
    assert header == HEADER  # the documented CSV contract
    assert len(rows) >= 10 and all(math.isfinite(v) for r in rows for v in r)
    curves = []  # one block per sigma3 (triaxial) or per cube size (large-triaxial)
    for s3, e, q, _ in rows:
        if e == 0.0 or not curves or curves[-1][0] != s3:
            curves.append((s3, []))
        curves[-1][1].append((e, q))
    for _, pts in curves:
        # each curve starts at the end of consolidation (q = 0) and shears: strain grows and q
        # ends near its maximum (a drained DC hardening curve has no peak before failure)
        assert pts[0] == (0.0, 0.0)
        assert all(b[0] > a[0] for a, b in zip(pts, pts[1:]))
        assert pts[-1][1] > 0.9 * max(q for _, q in pts) > 0
    for name in res.files:
        assert (out / name).stat().st_size > 0


def test_every_pressure_within_tolerance_and_fem_tighter(triaxial_run):
    res, _ = triaxial_run  # per-pressure metrics: the triaxial scene's (one sigma3 in large-triaxial)
    per = res.metrics["per_sigma3"]
    assert len(per) >= 2
    for p in per.values():
        assert p["converged"]
        assert p["q_rms_rel"] <= res.tolerances["q_rms_rel"].limit  # at every pressure
        # the FEM cube is homogeneous: it differs from the material point only by its
        # second-order increments, well below the lattice's boundary-layer error
        assert p["fem_q_rms_rel"] < p["q_rms_rel"]


def test_large_cubes_closer_to_the_material_point_with_more_particles_across(large_run):
    """large-triaxial's cubes one by one (its metric q_rms_rel is their maximum): the error falls
    with the particles across, n, as the boundary layer's softening (~0.45/n) does."""
    res, _ = large_run
    per = sorted(res.metrics["per_size"].values(), key=lambda p: p["n"])
    assert len({p["n"] for p in per}) >= 2
    assert all(b["q_rms_rel"] < a["q_rms_rel"] for a, b in zip(per, per[1:]) if b["n"] > a["n"])



def test_both_solvers_converge_with_particle_size_and_agree_within_the_explicit_tolerance():
    """Issues #7/#8 at small scale: the 300 kPa cube at 4 and 6 particles across, both solvers,
    the test level's 24 shear increments. The lattice's boundary layer (softer by ~0.45/n)
    shrinks with n, so each solver's q_rms_rel against the material point must fall from n = 4
    to 6. Both solve the same lattice equations and differ only in how an increment is
    integrated (explicit: first order, tangent at the increment's start; implicit: trapezoidal),
    so at each n they must agree to within the explicit run's own convergence tolerance: its
    change over the size step plus its change when the increments are doubled (the scene's
    implicit_vs_explicit criterion; the size step alone is not enough at 24 increments: measured
    0.0074 apart at n = 6 against a size step of 0.0063)."""
    import numpy as np

    from dlsm.material.calibration import fit_dc
    from dlsm.material.triaxial_data import read_triaxial_csv
    from verification.scenes import triaxial as tri

    tests = read_triaxial_csv(tri.DEFAULT_DATA)
    params, settings = fit_dc(tests, source="bundled").params, tri.SCENE_SETTINGS
    t = min(tests, key=lambda t: abs(t.sigma3_kpa - tri.SWEEP_SIGMA3_KPA))
    s3 = float(t.sigma3_kpa)
    eps_max = float(min(tri.EPS_CAP, np.max(t.eps_axial)))
    m = tri.LEVELS["test"].n_shear
    err = {}
    for solver, n, inc in [(s, n, m) for s in tri.SOLVERS for n in (4, 6)] + [("explicit", 6, 2 * m)]:
        d = tri.dlsm_triaxial(params, settings, s3, n, tri.SIDE_M, tri.shear_targets(eps_max, inc), solver, 4)
        assert d["converged"]
        err[solver, n, inc] = tri.compare(params, settings, s3, d)[0]
    for solver in tri.SOLVERS:
        assert err[solver, 6, m] < err[solver, 4, m], err
    own = abs(err["explicit", 4, m] - err["explicit", 6, m]) + abs(err["explicit", 6, 2 * m] - err["explicit", 6, m])
    for n in (4, 6):
        assert abs(err["implicit", n, m] - err["explicit", n, m]) < own, err
    assert tri.observed_order([tri.SIDE_M / 4, tri.SIDE_M / 6],
                              [err["explicit", 4, m], err["explicit", 6, m]]) > 0
