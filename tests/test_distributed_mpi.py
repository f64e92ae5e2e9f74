"""The explicit engine distributed by PETSc (dlsm.solvers.distributed): each rank owns a DMDA box
of the lattice and two ghost layers; under ``mpirun -n 2`` it follows the serial engine's own
trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent


@pytest.mark.mpi
def test_two_ranks_follow_the_serial_engine(mpi_answers, tmp_path):
    """A Duncan-Chang cube (tangent updated every step, masses rescaled every chunk) relaxed
    1500 steps: two ranks give the serial engine's displacements and stresses to round-off
    (1e-12 relative: the ranks run the same kernels on the same neighbour order, and only the
    reductions' summation order differs, which moves the unbalanced-force ratio, not the
    trajectory). Without the ghost exchange the same run is O(1) off (measured: 85 x the
    largest displacement). Each rank writes its piece of a parallel VTU."""
    script = HERE / "mpi" / "distributed_answers.py"
    s = mpi_answers(1, script, "serial")
    for mode in ("cut", "box"):  # the whole lattice cut on each rank; each rank's part built
        p = mpi_answers(2, script, mode)
        assert int(p["size"]) == 2
        assert int(p["local"]) < s["u"].shape[0]  # rank 0 holds a part of the lattice
        for key in ("u", "stress"):
            scale = np.abs(s[key]).max()
            assert scale > 0
            assert np.abs(p[key] - s[key]).max() <= 1e-12 * scale, (mode, key)
        _check_pvtu(tmp_path / f"distributed_answers_2_{mode}_state.pvtu", s["u"])


@pytest.mark.mpi
def test_a_non_finite_part_stops_every_rank(mpi_answers):
    """A NaN in the last rank's part only: every rank raises the same one-line FloatingPointError
    (the first failing rank's, naming the quantity), none is left waiting in the next
    reduction (the launch would hang until the subprocess timeout)."""
    p = mpi_answers(2, HERE / "mpi" / "distributed_answers.py", "nonfinite")
    assert int(p["size"]) == 2
    msgs = [str(m) for m in p["messages"]]
    assert len(msgs) == 2 and msgs[0] == msgs[1], msgs
    assert "displacement of particle" in msgs[0] and "nan" in msgs[0]


def _check_pvtu(index: Path, u: np.ndarray) -> None:
    """The parallel VTU: the index names one piece per rank and the arrays the pieces hold;
    the pieces together hold every particle once, with its displacement."""
    import xml.etree.ElementTree as ET

    import meshio

    root = ET.parse(index).getroot()
    pieces = [index.parent / e.get("Source") for e in root.iter("Piece")]
    names = {e.get("Name") for e in root.find("PUnstructuredGrid/PPointData")}
    assert len(pieces) == 2
    got = [meshio.read(f) for f in pieces]
    assert all(set(m.point_data) == names for m in got)
    disp = np.concatenate([m.point_data["displacement"] for m in got])
    assert disp.shape == u.shape  # each particle in one piece
    key = np.lexsort(u.T)
    assert np.array_equal(disp[np.lexsort(disp.T)], u[key])


@pytest.fixture(scope="module")
def quasi_ranks(tmp_path_factory):
    """The quasi-static driver's cube on 2 ranks (distributed_answers.py ``quasi``), for the
    driver's test and the checkpoint test's reference."""
    from conftest import run_answers

    return run_answers(tmp_path_factory.mktemp("quasi"), 2, HERE / "mpi" / "distributed_answers.py",
                       "quasi")


@pytest.mark.mpi
def test_two_ranks_run_the_quasi_static_driver(mpi_answers, quasi_ranks):
    """The serial quasi-static driver (load ramps, a displacement control, the trapezoidal DC
    scheme, measured sets) on a distributed state: the same steps per increment, the same
    displacements and stresses, and the measured sets' reactions and mean displacements summed
    over the ranks, all to round-off (1e-12: only the reductions' summation order differs;
    measured: identical fields, reactions 2e-16 apart)."""
    script = HERE / "mpi" / "distributed_answers.py"
    s = mpi_answers(1, script, "serial-quasi")
    p = quasi_ranks
    assert int(p["size"]) == 2
    assert np.array_equal(p["steps"], s["steps"])
    for key in ("u", "stress", "reaction", "mean_u"):
        scale = np.abs(s[key]).max()
        assert scale > 0
        assert np.abs(p[key] - s[key]).max() <= 1e-12 * scale, key


@pytest.mark.mpi
def test_a_scene_solve_is_cut_into_parts(mpi_answers):
    """A scene's code unchanged under mpirun: a whole state on every rank, modified after it was
    built (a weakened plane), one ``solve`` call per increment. ``solve`` cuts it into parts,
    carries the whole state's fields to the parts at each call and every rank's whole state
    holds the answer after it: the same bonds break in the same increments and u and the
    reactions are the serial run's to round-off (1e-12, as the distributed driver's own test:
    only the reductions' summation order differs)."""
    script = HERE / "mpi" / "distributed_answers.py"
    s = mpi_answers(1, script, "scene")
    p = mpi_answers(2, script, "scene")
    assert int(p["size"]) == 2 and int(p["local"]) < s["u"].shape[0]  # it ran by parts
    assert s["broken"].sum() > 0 and np.array_equal(p["broken"], s["broken"])
    assert np.array_equal(p["bond_state"], s["bond_state"])  # every rank's whole state
    for key in ("u", "reaction"):
        scale = np.abs(s[key]).max()
        assert np.abs(p[key] - s[key]).max() <= 1e-12 * scale, key


@pytest.mark.mpi
def test_two_ranks_break_the_same_bonds(mpi_answers):
    """A bar pulled apart (fracture on, a weakened plane in the second rank's ghost layers):
    the same bonds break in the same increments (counted once over the ranks, by the owner of
    each bond's first particle) and the displacements and reactions are the serial run's to
    round-off. Every rank decides a bond's breakage from the displacements of its two ends
    (Eq. 11), which it holds from their owners: no bond state is exchanged. Its pieces (the
    connected components once two planes are cut, distributed.component_labels) are the
    serial run's."""
    script = HERE / "mpi" / "distributed_answers.py"
    s = mpi_answers(1, script, "serial-fracture")
    p = mpi_answers(2, script, "fracture")
    assert int(p["size"]) == 2
    assert s["broken"].sum() > 0 and np.array_equal(p["broken"], s["broken"])
    rx = s["reaction"][:, 0]
    assert rx[int(np.argmax(rx)) + 1] < 0.5 * rx.max()  # the crack through: the force drops
    # the bar cut into three pieces (distributed_answers.pieces), the middle one on both ranks:
    # each labelled by its least global index, the ranks' graphs merged across the boxes round
    # by round, as the serial labels
    assert np.unique(s["labels"]).size >= 3 and np.array_equal(p["labels"], s["labels"])
    for key in ("u", "reaction"):
        scale = np.abs(s[key]).max()
        assert np.abs(p[key] - s[key]).max() <= 1e-12 * scale, key


@pytest.mark.mpi
def test_two_ranks_build_the_staged_dam(mpi_answers):
    """The paper's staged dam (its problem file, as `dlsm run` builds it, on 4.5 m particles: a
    clipped node lattice, a plane slice with wrapped bonds, ten layers placed one by one with
    their weight ramped, Duncan-Chang rockfill III, Euler scheme) on two ranks: the same steps
    per increment, the serial displacements and stresses, the foundation's reactions to
    round-off (1e-12)."""
    script = HERE / "mpi" / "distributed_answers.py"
    s = mpi_answers(1, script, "serial-dam")
    p = mpi_answers(2, script, "dam")
    assert int(p["size"]) == 2 and int(p["local"]) < s["u"].shape[0]
    assert np.array_equal(p["steps"], s["steps"])
    for key in ("u", "stress", "reaction"):
        scale = np.abs(s[key]).max()
        assert scale > 0
        assert np.abs(p[key] - s[key]).max() <= 1e-12 * scale, key


# how close the 2-rank line read-out comes to the serial one, of the largest displacement:
# explicit, round-off (the same trajectory); implicit, the solves' tolerance (the run's
# unbalanced-force ratio 1e-5 and the trapezoidal predictor's GMRES rtol 1e-4 leave each
# increment's answer uncertain at that level; the serial run is a direct solve, the parts
# GMRES + GAMG; measured 5.5e-6)
RUN_AGREEMENT = {"explicit": 1e-12, "implicit": 1e-4}


@pytest.mark.mpi
@pytest.mark.parametrize("solver", ["explicit", "implicit"])
def test_dlsm_run_under_two_ranks(tmp_path, solver):
    """`mpirun -n 2 dlsm run examples/embankment/embankment.toml --solver S`: the zoned,
    staged embankment on the distributed lattice (each rank its part, both solvers), its
    fields gathered on rank 0 at the end and written from there: the same increments and the
    same line read-out as the serial run (RUN_AGREEMENT). With the implicit solver ``--fem``
    too: under mpirun the FEM runs on the ranks (collective) and its line samples equal the
    serial FEM's (a direct solve below 30k dofs on one rank, CG to 1e-10 on two: 1e-8 of
    the largest, measured 1e-15)."""
    import csv
    import subprocess
    import sys

    from conftest import mpirun_prefix

    example = HERE.parent / "examples" / "embankment" / "embankment.toml"
    dlsm = str(Path(sys.executable).with_name("dlsm"))
    args = ["run", str(example), "--level", "test", "--solver", solver, "--no-progress"]
    args += ["--fem"] if solver == "implicit" else []
    prefix, env = mpirun_prefix(2)
    for cmd, out in (([dlsm], "serial"), ([*prefix, dlsm], "ranks")):
        r = subprocess.run([*cmd, *args, "-o", str(tmp_path / out)], env=env, capture_output=True,
                           text=True, timeout=300, check=False)
        assert r.returncode == 0, r.stderr[-3000:]
    rows = []
    for d in ("serial", "ranks"):
        with open(tmp_path / d / "lines.csv") as fh:
            rows.append(list(csv.reader(fh))[1:])
    a, b = (np.array([[float(x) for x in r[1:11]] for r in rr]) for rr in rows)
    assert a.shape == b.shape and a.shape[0] > 0
    assert np.array_equal(a[:, :4], b[:, :4])  # the same rows, read at the same points
    scale = np.abs(a[:, 4:7]).max()
    assert scale > 0 and np.abs(a[:, 4:7] - b[:, 4:7]).max() <= RUN_AGREEMENT[solver] * scale
    if solver == "implicit":  # the FEM's columns
        fem = np.abs(a[:, 7:10]).max()
        assert fem > 0 and np.abs(a[:, 7:10] - b[:, 7:10]).max() <= 1e-8 * fem


# how close two ranks come to one with the implicit solver, of each field's largest value: GMRES
# to a residual of 1e-10 on both sides (the serial run on the same matrix-free path), which the
# lattices' condition numbers (1e2-1e3) leave as up to 1e-7 (measured: cube 3e-9, notch 2e-10,
# dam 6e-12, the bar after 338 solves 4e-11; the bar against a serial LU drifted to 1e-5, each
# solve's error kept in the incremental bond forces)
IMPLICIT_AGREEMENT = 1e-7


@pytest.fixture(scope="module")
def implicit_runs(tmp_path_factory):
    """Every problem of distributed_implicit_answers.py serially and on 2 ranks, one launch
    each (the interpreter, numba and PETSc start-up paid once)."""
    from conftest import run_answers

    script = HERE / "mpi" / "distributed_implicit_answers.py"
    folder = tmp_path_factory.mktemp("implicit")
    return run_answers(folder, 1, script, "serial"), run_answers(folder, 2, script, "ranks")


@pytest.mark.mpi
@pytest.mark.parametrize("problem", ["cube", "notch", "dam", "bar"])
def test_two_ranks_solve_implicitly_as_one(implicit_runs, problem):
    """The implicit driver on the distributed layout (a shell-matrix K over each rank's owned
    rows, GAMG on the owned rows of the spring matrix, breakage events chosen over the ranks):
    the Duncan-Chang cube (pressure ramp and displacement control, trapezoidal scheme), the
    notch plate (one linear solve, the paper's springs), the staged dam (ten layers placed,
    Euler scheme) and the bar pulled apart event by event give the serial solver's answer to
    the solvers' tolerance (IMPLICIT_AGREEMENT for u, stress, reaction), with the same solves
    per increment and, for the bar, the very same bonds broken in the same increments."""
    s, p = ({k.split(":")[1]: v for k, v in r.items() if k.startswith(f"{problem}:")}
            for r in implicit_runs)
    assert int(p["size"]) == 2 and int(p["local"]) < s["u"].shape[0]
    assert np.array_equal(p["steps"], s["steps"])
    assert np.array_equal(p["broken"], s["broken"])
    assert np.array_equal(p["broken_ids"], s["broken_ids"])
    if problem == "bar":
        assert s["broken_ids"].size > 0
    for key in ("u", "stress", "reaction"):
        scale = np.abs(s[key]).max()
        assert scale > 0
        assert np.abs(p[key] - s[key]).max() <= IMPLICIT_AGREEMENT * scale, key


@pytest.mark.mpi
def test_two_ranks_checkpoint_and_resume(quasi_ranks, tmp_path):
    """A distributed quasi-static run (the DC cube on 2 ranks, a checkpoint every 100 steps)
    stopped by SIGTERM in the middle, sent to each rank a moment apart (launchers differ in
    what they forward: Open MPI 5's kills the ranks): both ranks agree to stop at the same
    chunk, each writes its own checkpoint (PATH's stem + .rankR-of-2), and the run resumed on 2
    ranks ends with the uninterrupted run's displacements bit for bit."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import mpirun_prefix

    script = HERE / "mpi" / "distributed_answers.py"
    ref = quasi_ranks
    ck = tmp_path / "cube.npz"
    files = [tmp_path / f"cube.rank{r}-of-2.npz" for r in range(2)]
    prefix, env = mpirun_prefix(2)
    out = tmp_path / "resumed.npz"
    cmd = [*prefix, sys.executable, str(script), str(out), "checkpointed", str(ck)]
    proc = subprocess.Popen([*cmd, "0"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    pids = [tmp_path / f"resumed.npz.pid{r}" for r in range(2)]
    t0 = time.monotonic()
    while not all(f.exists() for f in files + pids):  # the first periodic checkpoints
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    for f in pids:
        os.kill(int(f.read_text()), signal.SIGTERM)
        time.sleep(0.02)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0 and "SIGTERM received" in err, err[-3000:]
    assert not out.exists()  # stopped before the end
    from dlsm import checkpoint as ckp

    stops = [ckp.read_checkpoint(f) for f in files]  # both ranks at the same point, mid-run
    assert stops[0].increment_index == stops[1].increment_index < 4
    assert stops[0].state.steps == stops[1].state.steps > 0
    r = subprocess.run([*cmd, "1"], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert np.array_equal(np.load(out)["u"], ref["u"])


@pytest.mark.mpi
def test_two_ranks_resume_an_implicit_run_bit_for_bit(tmp_path):
    """The implicit driver on 2 ranks (the DC cube, four increments, the multigrid's GAMG set up
    once in the first and reused with new values after) killed in its third increment and
    resumed from each rank's checkpoint of the second: the uninterrupted run's displacements and
    stresses bit for bit (each rank's GAMG set up again with the checkpointed set-up values,
    then the current ones; set up afresh instead, the answer moved by 2e-11 of its largest)."""
    import subprocess
    import sys

    from conftest import mpirun_prefix
    from dlsm import checkpoint as ckp

    script = HERE / "mpi" / "distributed_answers.py"
    prefix, env = mpirun_prefix(2)
    ck = tmp_path / "cube.npz"

    def run(out: str, k: int):
        return subprocess.run([*prefix, sys.executable, str(script), str(tmp_path / out),
                               "implicit-checkpointed", str(ck), str(k)], env=env,
                              capture_output=True, text=True, timeout=300)

    ref = run("ref.npz", -1)
    assert ref.returncode == 0, ref.stderr[-3000:]
    killed = run("killed.npz", 2)
    assert killed.returncode != 0 and "simulated kill" in killed.stderr, killed.stderr[-3000:]
    stops = [ckp.read_checkpoint(tmp_path / f"cube.rank{r}-of-2.npz") for r in range(2)]
    assert stops[0].increment_index == stops[1].increment_index == 2
    assert "ls.setup_data" in stops[0].aux
    resumed = run("resumed.npz", 0)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    a, b = np.load(tmp_path / "ref.npz"), np.load(tmp_path / "resumed.npz")
    assert np.array_equal(a["u"], b["u"]) and np.array_equal(a["stress"], b["stress"])
