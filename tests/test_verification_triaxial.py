"""The triaxial and large-triaxial verification scenes at level "test" through the runner:
DLSM cubes against the material-point integration and the DC FEM, within the scenes' own
tolerances (each with its physical reason in the scene module), and the contract's curve file."""

import csv
import math

import pytest

from verification.runner import run_scene

HEADER = ["sigma3_kpa", "eps_axial", "q_kpa", "eps_vol"]


@pytest.fixture(scope="module", params=["triaxial", "large-triaxial"])
def scene_run(request, tmp_path_factory):
    results = tmp_path_factory.mktemp("results")
    res = run_scene(request.param, "test", data=None, options={}, solver="explicit", results=results)
    return res, results / request.param / "test"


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
    assert header == HEADER  # the contract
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


def test_every_pressure_within_tolerance_and_fem_tighter(scene_run):
    res, _ = scene_run
    if res.scene != "triaxial":
        pytest.skip("per-pressure metrics belong to the triaxial scene")
    per = res.metrics["per_sigma3"]
    assert len(per) >= 2
    for p in per.values():
        assert p["converged"]
        assert p["q_rms_rel"] <= res.tolerances["q_rms_rel"].limit  # at every pressure
        # the FEM cube is homogeneous: it differs from the material point only by its
        # second-order increments, well below the lattice's boundary-layer error
        assert p["fem_q_rms_rel"] < p["q_rms_rel"]
