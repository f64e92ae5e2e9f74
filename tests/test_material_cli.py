"""``dlsm fit`` / ``dlsm predict`` end to end on the bundled example and on files written here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import TABLE1, DCParams, DCSettings

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "triaxial_rockfill_synthetic.csv"
DATA = Path(__file__).resolve().parent / "data"
LAB_EXPORT_COLUMNS = ('test_id=Test,sigma3_kpa=Eff. cell pressure (kPa),eps_axial=Axial strain (%),'
                      'q_kpa=Deviator stress (kPa),eps_vol=Volumetric strain (%)')


def run_dlsm(argv, monkeypatch) -> int:
    from dlsm import cli

    monkeypatch.setattr(cli, "COMMANDS", {k: v for k, v in cli.COMMANDS.items() if k in ("fit", "predict")})
    return cli.main(argv)


def test_fit_json_on_example_returns_table1(monkeypatch, capsys, tmp_path):
    assert run_dlsm(["fit", str(EXAMPLE), "--json", "-o", str(tmp_path / "p.json")], monkeypatch) == 0
    d = json.loads(capsys.readouterr().out)
    assert {"c_kpa", "phi_deg", "K", "n", "Rf", "G", "F", "D", "pa_kpa", "tests"} <= set(d)
    ref = TABLE1["I"].to_dict()  # the example is rockfill I with 0.5 % noise and softening
    for k in ("c_kpa", "phi_deg", "K", "Rf", "G", "F"):
        assert d[k] == pytest.approx(ref[k], rel=0.05), k
    assert len(d["tests"]) == 4
    for t in d["tests"]:
        assert {"sigma3_kpa", "q_rms_rel", "ev_rms"} <= set(t)
        assert t["q_rms_rel"] < 0.01  # 0.5 % noise per reading
    # rockfill I at 300 kPa has nu_t > 0.5; the cap must be reported
    assert [t["nu_cap_hit"] for t in d["tests"]] == [True, False, False, False]
    assert DCParams.from_dict(json.loads((tmp_path / "p.json").read_text())).K == pytest.approx(d["K"])


def test_fit_table_and_plot(monkeypatch, capsys, tmp_path):
    png = tmp_path / "fit.png"
    assert run_dlsm(["fit", str(EXAMPLE), "--plot", str(png)], monkeypatch) == 0
    out = capsys.readouterr().out
    assert "q_rms/q_peak" in out and "nu_t > nu_cap" in out
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert np.unique(img.reshape(-1, img.shape[-1]), axis=0).shape[0] > 20  # curves in several colours


@pytest.mark.parametrize("model", ["original", "modified"])
def test_predict_writes_driver_curves(model, monkeypatch, tmp_path):
    pj = tmp_path / "p.json"
    pj.write_text(json.dumps(TABLE1["III"].to_dict()))
    out = tmp_path / "c.csv"
    rc = run_dlsm(["predict", str(pj), "--sigma3", "900", "--eps-max", "0.1", "--model", model, "-o", str(out)], monkeypatch)
    assert rc == 0
    assert out.read_text().splitlines()[0] == "eps_axial,q_kpa,eps_vol"
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    ref = predict_curves(TABLE1["III"], 900.0, eps_max=0.1, n_steps=300, settings=DCSettings(modified=model == "modified"))
    assert np.allclose(data[:, 1], ref.q_kpa, rtol=1e-7) and np.allclose(data[:, 2], ref.eps_vol, rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("content,args,msg", [
    ("{not json", ["--sigma3", "300"], "not valid JSON"),
    ('{"c_kpa": 1}', ["--sigma3", "300"], "missing parameter(s)"),
    (None, ["--sigma3", "-5"], "--sigma3 must be a positive pressure"),
    (None, ["--sigma3", "300", "--eps-max", "5"], "--eps-max must lie in (0, 1]"),
])
def test_predict_bad_input(content, args, msg, monkeypatch, capsys, tmp_path):
    pj = tmp_path / "p.json"
    pj.write_text(content if content is not None else json.dumps(TABLE1["I"].to_dict()))
    assert run_dlsm(["predict", str(pj)] + args, monkeypatch) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err and err.count("\n") == 1


# -- parameter ranges (DCParams) --------------------------------------------------------------
@pytest.mark.parametrize("change,msg", [
    ({"K": -500.0}, "K must lie in (0, 1e6]"),
    ({"K": 0}, "K must lie in (0, 1e6]"),
    ({"K": 1e7}, "K must lie in (0, 1e6]"),
    ({"n": 300.0}, "n must lie in [-2, 3]"),
    ({"c_kpa": 2e6}, "c_kpa must lie in [0, 1e6]"),
    ({"phi_deg": 90.0}, "phi_deg must lie in [0, 90)"),
    ({"phi_deg": -3.0}, "phi_deg must lie in [0, 90)"),
    ({"c_kpa": -1.0}, "c_kpa must lie in [0, 1e6]"),
    ({"c_kpa": 0.0, "phi_deg": 0.0}, "c_kpa and phi_deg are both 0"),
    ({"Rf": 1.2}, "Rf must lie in (0, 1]"),
    ({"Rf": 0.0}, "Rf must lie in (0, 1]"),
    ({"pa_kpa": 101325.0}, "pa_kpa must lie in [1, 10000]"),
    ({"n": "abc"}, "parameter n: 'abc' is not a number"),
    ({"G": [0.3]}, "parameter G: [0.3] is not a number"),
    ({"F": True}, "parameter F: True is not a number"),
    ({"D": None}, "parameter D: None is not a number"),
    ({"n": 1e400}, "parameter n must be a finite number"),  # JSON 1e400 reads as inf
    # each value in range, but E_i or q_f not finite and positive at the confinement asked for
    ({"K": 1e6, "n": 3.0, "sigma3": "1e150"}, "E_i = K p_a (sigma3/p_a)^n is inf kPa at sigma3 = 1e+150 kPa"),
    ({"n": -2.0, "sigma3": "1e200"}, "E_i = K p_a (sigma3/p_a)^n is 0 kPa at sigma3 = 1e+200 kPa"),
    ({"phi_deg": 89.0, "sigma3": "1e305"}, "q_f = inf kPa at sigma3 = 1e+305 kPa"),
])
def test_predict_refuses_parameters_out_of_range(change, msg, monkeypatch, capsys, tmp_path):
    d = TABLE1["I"].to_dict()
    d.update(change)
    sigma3 = d.pop("sigma3", "300")
    pj = tmp_path / "p.json"
    pj.write_text(json.dumps(d).replace("Infinity", "1e400"))
    assert run_dlsm(["predict", str(pj), "--sigma3", sigma3], monkeypatch) == 2
    err = capsys.readouterr().err
    assert f"{pj}: " in err and msg in err and "Traceback" not in err and err.count("\n") == 1, err


def test_negative_n_and_d_are_accepted():
    # what fits of real curves can give: E_i falling with sigma3 (n < 0), nu_t falling with strain (D < 0)
    p = DCParams(10.0, 30.0, 300.0, -0.2, 0.9, 0.3, 0.05, -1.5)
    assert p.n == -0.2 and p.D == -1.5


@pytest.mark.parametrize("data,options", [
    (EXAMPLE, []),
    (DATA / "measured_karlsruhe_fine_sand.csv", []),
    (DATA / "measured_karlsruhe_lab_export.csv", ["--strain-unit", "percent", "--columns", LAB_EXPORT_COLUMNS]),
])
def test_fit_parameters_of_every_bundled_file_are_in_range(data, options, monkeypatch, capsys, tmp_path):
    """The ranges refuse nothing the fitter gives on the bundled data: the written file predicts."""
    pj = tmp_path / "p.json"
    assert run_dlsm(["fit", str(data), "-o", str(pj)] + options, monkeypatch) == 0
    capsys.readouterr()
    out = tmp_path / "c.csv"
    assert run_dlsm(["predict", str(pj), "--sigma3", "200", "--steps", "20", "-o", str(out)], monkeypatch) == 0
    q = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1]
    assert np.all(np.isfinite(q)) and q[-1] > 0 and np.all(np.diff(q) >= 0)


def test_output_into_a_closed_pipe_ends_quietly(tmp_path):
    """``dlsm predict ... | head -1`` where the reader has gone before dlsm writes: dlsm stops
    with the shell's SIGPIPE status (141) and no traceback."""
    import subprocess
    import sys

    pj = tmp_path / "p.json"
    pj.write_text(json.dumps(TABLE1["II"].to_dict()))
    proc = subprocess.Popen([sys.executable, "-m", "dlsm.cli", "predict", str(pj), "--sigma3", "300"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader goes away before the first write
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err
