"""The report is regenerated from saved results alone, and every number in it is traceable."""

import json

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


def test_unknown_scene_is_a_one_line_error(capsys):
    assert main(["run", "no-such-scene", "--level", "test"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown scene 'no-such-scene'" in err
