"""The report is regenerated from saved results alone, and every number in it is traceable."""

import json

import pytest

from verification.convergence import observed_order, size_studies
from verification.report import report_names, write_report
from verification.runner import main, run_scene


def test_report_is_rebuilt_from_saved_summaries(tmp_path):
    results = tmp_path / "results"
    run_scene("patch", "test", data=None, options={}, solver="implicit", results=results)
    summary = json.loads((results / "patch" / "test" / "summary.json").read_text())
    out = tmp_path / "reports"
    html = write_report(results, "test", out)
    md = (out / report_names("test")[0]).read_text()
    # the verdict and the metric as saved, with the summary's path next to it
    assert "## patch — PASSED" in md
    assert f"{summary['metrics']['E_rel_error']:.4g}" in md
    assert str(results / "patch" / "test" / "summary.json") in md
    # scenes without results are named, not silently dropped
    assert "No results at this level for:" in md and "dam-settlement" in md
    # figures are copied next to the report and referenced from both pages
    figs = sorted((out / "figures" / "test").glob("patch_*.png"))
    assert figs and all(f.stat().st_size > 1000 for f in figs)
    page = html.read_text()
    assert all(f"figures/test/{f.name}" in page and f"figures/test/{f.name}" in md for f in figs)
    # the convergence table: the patch's size study (two sizes at test) with the order of the
    # saved rows
    rows = summary["convergence"]
    order = observed_order([r["size_m"] for r in rows], [r["error"] for r in rows])
    line = next(ln for ln in md.splitlines() if ln.startswith("| patch | implicit | E_app relative"))
    assert f"| {order:.2f} |" in line


def test_size_studies_take_the_size_rows_of_each_solver():
    # errors C h^2 with a 1 % perturbation: the least-squares slope is 2 within the
    # perturbation's log (0.01 / log(4) ~ 0.01 over a factor 4 in h)
    hs = [0.004, 0.002, 0.001]
    wobble = [1.0, 1.01, 0.99]
    rows = [{"method": "dlsm-implicit", "size_m": h, "error": 3.0 * h * h * w, "study": "size"}
            for h, w in zip(hs, wobble)]
    rows += [{"method": "dlsm-implicit", "size_m": 0.002, "error": 9.0, "study": "increments"},
             {"method": "dlsm-explicit", "size_m": 0.002, "error": 0.1},  # one size: no order
             {"method": "fem-P2", "size_m": 0.004, "error": 0.1}, {"method": "fem-P2", "size_m": 0.002, "error": 0.01}]
    (st,) = size_studies(rows, {"error": "e"})
    assert st["method"] == "dlsm-implicit" and st["sizes_m"] == hs
    assert st["observed_order"] == pytest.approx(2.0, abs=0.02)


def test_unknown_scene_is_a_one_line_error(capsys):
    assert main(["run", "no-such-scene", "--level", "test"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown scene 'no-such-scene'" in err
