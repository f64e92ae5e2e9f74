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


def test_every_pressure_within_tolerance(triaxial_run):
    res, _ = triaxial_run  # per-pressure metrics: the triaxial scene's (one sigma3 in large-triaxial)
    per = res.metrics["per_sigma3"]
    assert len(per) >= 2
    for p in per.values():
        assert p["converged"]
        assert p["q_rms_rel"] <= res.tolerances["q_rms_rel"].limit  # at every pressure
        assert p["ev_rms"] <= res.tolerances["ev_rms"].limit
        assert p["fem_q_rms_rel"] <= res.tolerances["fem_q_rms_rel"].limit


def test_large_cubes_of_every_n_give_the_small_cubes_curve(large_run):
    """large-triaxial's cubes one by one: the node lattice carries the homogeneous cube exactly,
    so cubes of other n than the small cube's give its curve (no size effect at fixed particle
    size), to the relaxation tolerance."""
    res, _ = large_run
    per = sorted(res.metrics["per_size"].values(), key=lambda p: p["n"])
    assert len({p["n"] for p in per}) >= 2
    assert all(p["q_rms_rel_vs_small"] <= res.tolerances["q_rms_rel_vs_small_max"].limit for p in per)


def test_node_lattice_cube_is_exact_at_any_size_and_both_solvers_agree():
    """The 300 kPa cube at 3 and 5 particles across, both solvers, the test level's 24 shear
    increments. On the node lattice every particle follows the material point's stress path,
    so the q error is the increments' alone: the same at n = 3 and 5 (to the relaxation
    tolerance, 1e-4 of the forces: 1e-3 of q_f leaves room for its effect on the curve), within
    the scene's limit for both solvers (they integrate an increment differently: explicit first
    order, implicit trapezoidal), and far below the paper's lattice at n = 5, whose boundary
    layer softens the cube by about 0.45 / n (measured 7 % of q_f at n = 6)."""
    import numpy as np

    from dlsm.material.calibration import fit_dc
    from dlsm.material.triaxial_data import read_triaxial_csv
    from verification.scenes import triaxial as tri

    tests = read_triaxial_csv(tri.DEFAULT_DATA)
    params, settings = fit_dc(tests, source="bundled").params, tri.SCENE_SETTINGS
    t = min(tests, key=lambda t: abs(t.sigma3_kpa - tri.SWEEP_SIGMA3_KPA))
    s3 = float(t.sigma3_kpa)
    targets = tri.shear_targets(float(min(tri.EPS_CAP, np.max(t.eps_axial))), tri.LEVELS["test"].n_shear)
    err = {}
    for solver in tri.SOLVERS:
        for n in (3, 5):
            d = tri.dlsm_triaxial(params, settings, s3, n, tri.SIDE_M, targets, solver, 4)
            assert d["converged"]
            err[solver, n] = tri.compare(params, settings, s3, d)[0]
        assert abs(err[solver, 3] - err[solver, 5]) < 1e-3, err
        assert err[solver, 5] < tri.INCREMENT_Q_TOL, err
    paper = tri.dlsm_triaxial(params, settings, s3, 5, tri.SIDE_M, targets, "implicit", 4, boundary="paper")
    assert tri.compare(params, settings, s3, paper)[0] > 10 * err["implicit", 5], err
