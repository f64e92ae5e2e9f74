"""Problem files (dlsm run): the examples by both methods, zoned materials, and bad files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from dlsm import cli
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1
from dlsm.material.models import DCMaterial, ElasticMaterial, Zoned
from dlsm.problem.read import read_problem
from dlsm.state import new_state

ROOT = Path(__file__).resolve().parents[1]
EMBANKMENT = ROOT / "examples" / "embankment" / "embankment.toml"
FOOTING = ROOT / "examples" / "footing" / "footing.toml"
SLOPE = ROOT / "examples" / "slope" / "slope.toml"


def _run(tmp_path: Path, problem: Path, *extra: str) -> dict:
    out = tmp_path / "out"
    rc = cli.main(["run", str(problem), "--level", "test", "--no-progress", "-o", str(out), *extra])
    assert rc == 0
    return json.loads((out / "summary.json").read_text())


def test_embankment_by_both_methods(tmp_path):
    """The zoned, staged embankment (shell fitted from the measured CSV on reading): DLSM and
    FEM within h/H = 2.5/10 on every line. The lattice's error is first order in h at the
    slopes and the layers' temporary tops (the dam scene measures it); at test a layer is one
    particle thick. (At quick, h/H = 5 %, it is 0.05-1.2 % at the peaks: docs/problem_files.md.)"""
    s = _run(tmp_path, EMBANKMENT, "--fem")
    assert s["dlsm"]["converged"]
    assert "fitted from shell_karlsruhe_fine_sand.csv" in [m["source"] for m in s["materials"]]
    assert set(s["comparison"]) == {"centre", "upstream_shell", "mid_height"}
    for name, c in s["comparison"].items():
        assert c["peak_rel_error"] <= 0.25, name
        assert c["rms_rel"] <= 0.25, name
    out = tmp_path / "out"
    for f in ("curves.csv", "lines.csv", "state.vtu", "report.html", "line_centre.png"):
        assert (out / f).stat().st_size > 0


def test_footing_cracks_after_a_linear_start(tmp_path):
    """The footing pushed into brittle rock: linear (reaction proportional to the displacement,
    no bond broken) until the tensile stretch reaches u_n*, then bonds break; the first increment
    agrees with the linear-elastic FEM within h/B = 1/4 (first order in h at the footing's
    edges, where the traction is singular)."""
    s = _run(tmp_path, FOOTING, "--fem", "--solver", "explicit")
    h = s["engine"]["history"]
    ry = [r[1] for r in h["reaction_n"]["footing"]]
    k = h["label"].index("loading (1/10)")
    assert h["broken"][k] == 0 and h["broken"][k + 1] == 0
    # linear up to round-off and the relaxation's tolerance (1e-5 of the forces)
    assert abs(ry[k + 1] - 2 * ry[k]) <= 1e-4 * abs(ry[k + 1])
    assert s["dlsm"]["broken_bonds"] > 0
    assert s["fem"]["first_increment_only"]
    for name, c in s["comparison"].items():
        assert c["peak_rel_error"] <= 0.25, name


def test_undercut_slope_loaded_to_failure(tmp_path):
    """The footing on the rock ledge, pushed past the peak (displacement control): linear up to
    the first break, the reaction peaks after bonds start to break and falls to nothing once the
    ledge has broken off (below 2 % of the peak: the relaxation's noise on a parted body). The
    first increment agrees with the linear-elastic FEM within h/t = 1/3 (t the ledge's 3 m
    thickness: first order in h at the re-entrant corner and the footing's edges)."""
    s = _run(tmp_path, SLOPE, "--fem", "--solver", "explicit")
    h = s["engine"]["history"]
    ry = np.array([-r[1] for r in h["reaction_n"]["footing"]])
    k = h["label"].index("loading (1/12)")
    assert h["broken"][k] == 0
    load = ry[k:]
    peak = int(np.argmax(load))
    assert 0 < peak < load.size - 1  # a peak inside the run, after the first increment
    assert sum(h["broken"][k:k + peak + 1]) > 0  # bonds broke on the way to the peak
    assert load[-1] < 0.02 * load[peak]  # the ledge has parted
    assert s["fem"]["first_increment_only"]
    for name, c in s["comparison"].items():
        assert c["peak_rel_error"] <= 1.0 / 3.0, name


def test_zoned_material_of_one_kind_is_the_single_material():
    """Two zones of the same elastic material give the single material's state bit for bit, and
    an elastic zone in a Duncan-Chang state keeps its E and nu."""
    lat = cubic_box_lattice((4, 4, 6), 0.25, boundary="cells")
    z = lat.x0[:, 2]
    lat.sets["lower"] = np.nonzero(z < 0.6)[0]
    lat.sets["upper"] = np.nonzero(z >= 0.6)[0]
    m = ElasticMaterial(50e6, 0.3)
    one = new_state(lat, m, 2000.0)
    two = new_state(lat, Zoned(("lower", "upper"), (m, m)), 2000.0)
    for name in ("kn_p", "ks_p", "kv_p", "E_t", "nu_t", "mass"):
        assert np.array_equal(getattr(one, name), getattr(two, name)), name
    mixed = new_state(lat, Zoned(("lower", "upper"), (m, DCMaterial(TABLE1["III"]))), 2000.0)
    lower = mixed.zone == 0
    assert np.all(mixed.E_t[lower] == 50e6) and np.all(mixed.nu_t[lower] == 0.3)
    assert np.all(mixed.E_t[~lower] != 50e6)


def _bad(tmp_path: Path, edit, capsys) -> str:
    """Copy the embankment example, edit its TOML, run it: exit 2 and one line on stderr."""
    d = tmp_path / "p"
    shutil.copytree(EMBANKMENT.parent, d)
    f = d / "embankment.toml"
    f.write_text(edit(f.read_text()))
    rc = cli.main(["run", str(f), "--level", "test", "--no-progress", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("edit, expect", [
    (lambda t: t.replace("vertical = \"y\"", "vertical = \"y\"\nunits = \"SI\""), "problem.units: unknown key"),
    (lambda t: t.replace("group = \"sides\"", "group = \"side\""), "restraint[2].group: no face group 'side'"),
    (lambda t: t.replace("density = 1900.0", "density = 1.9"), "material[2].density: 1.9 kg/m^3 out of range"),
    (lambda t: t.replace("parameters = \"core_parameters.json\"\n", ""), "material[3].triaxial: a duncan-chang material needs its data"),
    (lambda t: t.replace("below = 10.0", "below = 9.0"), "stage: the stages leave"),
    (lambda t: t.replace("E = 5.0e8", "E = -5.0e8"), "material[1].E: -5e+08 Pa out of range"),
    (lambda t: t.replace("triaxial = \"shell_karlsruhe_fine_sand.csv\"", "triaxial = \"nothere.csv\""), "material[2].triaxial: no such file"),
    (lambda t: t.replace("[sizes]", "[sizes\n"), "not valid TOML"),
    (lambda t: t.replace("parameters = \"core_parameters.json\"", "table1 = \"IV\""),
     "material[3].table1: must be one of I, II, III"),
    (lambda t: t.replace("parameters = \"core_parameters.json\"", "parameters = { K = 300.0 }"),
     "material[3].parameters.c_kpa: missing"),
    (lambda t: t + "\n[[restraint]]\npoint = [1.0, 1.0, 0.0]\nfix = [\"y\"]\n",
     "point: no mesh vertex at [1.0, 1.0, 0.0]"),
])
def test_bad_problem_file_one_line(tmp_path, capsys, edit, expect):
    assert expect in _bad(tmp_path, edit, capsys)


def test_geo_that_runs_commands_is_refused(tmp_path, capsys):
    """A .geo can run programs (SystemCall): refused before gmsh reads it, naming the line."""
    geo = tmp_path / "m.geo"
    geo.write_text('SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\nSystemCall "touch hacked";\n'
                   'Physical Volume("solid") = {1};\n')
    toml = tmp_path / "p.toml"
    toml.write_text('[problem]\nname = "m"\n[geometry]\nkind = "file"\npath = "m.geo"\n'
                    '[sizes]\nparticle_size = { test = 0.5, quick = 0.5, full = 0.5 }\n'
                    'mesh_size = { test = 0.5, quick = 0.5, full = 0.5 }\n'
                    '[[material]]\ngroups = ["solid"]\nmodel = "elastic"\nE = 1e9\nnu = 0.2\ndensity = 2000.0\n'
                    '[[restraint]]\ngroup = "x0"\nfix = ["x"]\n')
    rc = cli.main(["run", str(toml), "--level", "test", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "m.geo:3: SystemCall runs a command" in err
    assert not (Path.cwd() / "hacked").exists() and not (tmp_path / "hacked").exists()


def test_problem_file_paths_resolve_relative_to_the_file(tmp_path, monkeypatch):
    """Run from another folder: the CSV and JSON next to the file are found."""
    monkeypatch.chdir(tmp_path)
    p = read_problem(EMBANKMENT)
    assert [m.source for m in p.materials][1:] == ["fitted from shell_karlsruhe_fine_sand.csv",
                                                   "parameters from core_parameters.json"]


def test_notch_is_defined_once(tmp_path):
    """Change E (and the traction) in the notch's problem file: the DLSM scene and the FEM
    reference both follow. Linear elasticity with a traction load: doubling E halves every
    displacement, doubling the traction doubles the stress, in each method to its solver's
    tolerance (the DLSM's implicit solve 1e-5 of the forces, the FEM's CG 1e-10)."""
    from dlsm.geometry.scenes import notch_plate
    from dlsm.problem import PAPER
    from reference_fem.api import solve_notch_plate
    from verification.scenes import notch

    text = (PAPER / "notch.toml").read_text()
    assert "E = 30.0e9" in text and "value = [1.0e6, 0.0, 0.0]" in text
    f = tmp_path / "notch.toml"
    f.write_text(text.replace("E = 30.0e9", "E = 60.0e9").replace("[1.0e6, 0.0", "[2.0e6, 0.0"))
    changed = read_problem(f)
    scene = notch_plate(mesh_size_m=0.008, notch_mesh_size_m=0.004)
    runs = [notch.dlsm_profile(scene, 0.005, "implicit", problem=p) for p in (notch.PROBLEM, changed)]
    u0, u1 = (r["state"].u for r in runs)
    # displacement: x E/E0 = 1/2 from E, x 2 from the traction: the same displacement
    assert np.max(np.abs(u1 - u0)) <= 1e-4 * np.max(np.abs(u0))
    assert np.allclose(runs[1]["sxx"], 2.0 * runs[0]["sxx"], rtol=1e-4)
    pt = np.array([[0.2, 0.05, 0.005]])
    fem = [solve_notch_plate(0.008, 0.004, degree=1, scene=scene, sample_points_m=pt, problem=p)
           for p in (notch.PROBLEM, changed)]
    from reference_fem.api import sample_points

    d0, d1 = (sample_points(s, pt)[0, 0] for s in fem)
    assert abs(d1 - d0) <= 1e-6 * abs(d0)
    assert np.isclose(fem[1].extra["points_sxx_pa"][0], 2.0 * fem[0].extra["points_sxx_pa"][0], rtol=1e-6)


def test_paper_patch_by_its_problem_file(tmp_path):
    """The patch problem run as a problem file: uniform stress, which the node lattice carries
    exactly and the P2 FEM represents exactly, so the two agree along the axis to the implicit
    solve's tolerance (1e-5 of the forces); 1e-3 leaves a hundred times that."""
    from dlsm.problem import PAPER

    s = _run(tmp_path, PAPER / "patch.toml", "--fem")
    c = s["comparison"]["axis_x"]
    assert c["peak_rel_error"] <= 1e-3 and c["rms_rel"] <= 1e-3


def test_paper_dam_by_its_problem_file(tmp_path):
    """The dam-settlement problem run by `dlsm run` (the generic problem pipeline, not the
    scene's code): DLSM and staged DC FEM within the scene's own tolerance at this particle
    size, h/H = 2.25/45 (first order in h at the cut slopes and the layers' tops)."""
    from dlsm.problem import PAPER
    from verification.scenes import dam_settlement

    s = _run(tmp_path, PAPER / "dam-settlement.toml", "--fem")
    lim = dam_settlement.tolerances("test")["settlement_max_rel_error"].limit
    assert lim == pytest.approx(2.25 / 45.0)
    for name in ("vertical_1", "vertical_2"):
        c = s["comparison"][name]
        assert c["peak_rel_error"] <= lim and c["rms_rel"] <= lim, name


@pytest.mark.parametrize("name", ["notch", "patch", "triaxial", "large-triaxial", "notched-tension",
                                  "dam-settlement", "dam-seismic"])
def test_each_paper_scene_reads_its_problem_file(name):
    """Each paper scene takes its set-up from its problem file (dlsm/problem/paper/NAME.toml):
    the scene's PROBLEM is that file's problem, and its material is the file's."""
    from dlsm.problem import PAPER, paper_problem
    from verification.registry import available

    scene = available()[name]
    p = paper_problem(name)
    assert scene.PROBLEM.source == str(PAPER / f"{name}.toml") and scene.PROBLEM.name == name
    assert scene.PROBLEM.material() == p.material()
