"""dam-settlement at level "test": DLSM staged DC construction against the staged DC FEM."""

from __future__ import annotations

import csv
import math

import pytest

pytest.importorskip("dolfinx")

from verification.runner import run_scene  # noqa: E402
from verification.scenes import dam_settlement as scene  # noqa: E402


def test_dam_settlement_test_level(tmp_path):
    res = run_scene("dam-settlement", "test", data=None, options={}, solver="explicit", results=tmp_path)
    # the contract's metrics within the scene's tolerances (each with its physical reason)
    for name, ok in res.checks.items():
        assert ok, f"{name} = {res.metrics.get(name)} > {scene.TOLERANCES[name].limit}"
    assert res.passed and res.metrics["dlsm_converged"]
    # the linear-elastic twin isolates the lattice: its peak settlement is closer to the FEM's
    # than the DC run's (DC amplifies stress errors through E_t ~ (1 - S)^2)
    assert res.metrics["le_settlement_max_rel_error"] < res.metrics["settlement_max_rel_error"] + 0.02
    # a 45 m rockfill dam settles by decimetres, not millimetres or metres (rho g H / E_t)
    assert 0.05 < res.metrics["fem_settlement_max_m"] < 2.0
    out = tmp_path / "dam-settlement" / "test"
    assert (out / "summary.json").is_file()
    for tag in ("dc", "le"):
        with open(out / f"dam_{tag}_profiles.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert {r["line"] for r in rows} == {"vertical_1", "vertical_2", "horizontal_1"}
        assert len(rows) > 30
        assert all(math.isfinite(float(r["dlsm_u_m"])) and math.isfinite(float(r["fem_u_m"])) for r in rows)
        # settlement is downward on the vertical lines at every row above the fixed foundation row
        vert = [r for r in rows if r["line"] != "horizontal_1" and float(r["y_m"]) > 3.0]
        assert all(float(r["dlsm_u_m"]) < 0 and float(r["fem_u_m"]) < 0 for r in vert)
