"""Checkpoints (dlsm.checkpoint) and resumed quasi-static runs: a run stopped at a random step
(an exception, as from kill -9; SIGINT; SIGTERM; SIGKILL of a subprocess) and resumed gives the
uninterrupted run's result bit for bit."""

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dlsm import checkpoint as ckp
from dlsm.errors import InputError
from dlsm.solvers import explicit as ex
from dlsm.solvers.run import History

# A small Duncan-Chang cube: isotropic loading, then displacement-controlled axial increments
# (stiffnesses change every step, mass scaling and dt are re-evaluated every chunk: everything
# a resume must restore exactly). ~1250 steps in 5 increments.
SCENE = textwrap.dedent('''
    import numpy as np
    from dlsm import measure
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.duncan_chang import TABLE1, DCSettings
    from dlsm.solvers import explicit as ex
    from dlsm.solvers.run import Increment
    from dlsm.state import EngineSettings, new_state
    from dlsm.material.models import DCMaterial

    def build(n=5):
        lat = cubic_box_lattice((n, n, n), 1.0e-3)
        mat = DCMaterial(TABLE1["I"], DCSettings())
        st = new_state(lat, mat, 2000.0, EngineSettings())
        c = Conditions(lat)
        for a in range(3):
            c.roller(measure.face_pair(a)[0], a)
        for name in "xyz":
            c.pressure(f"{name}1", 1.0, name=name)
        c.displacement_control("axial", "z1", 2)
        return st, c

    INCS = [Increment(factors=dict(x=p, y=p, z=p), label=f"iso {p:g}") for p in (50e3, 100e3)]
    INCS += [Increment(factors=dict(z=0.0), displacements_m={"axial": -e * 5e-3},
                          label=f"axial {e:g}") for e in (0.001, 0.002, 0.003)]
    QS = ex.QuasiStaticSettings(tol=1e-5, max_steps=3000)
''')
NS: dict = {}
exec(SCENE, NS)
build, INCS, QS = NS["build"], NS["INCS"], NS["QS"]
SETS = ["z1"]
EVERY = 100  # checkpoint every 100 relaxation steps (2 chunks of check_interval 50)


def run(path=None, resume=False):
    st, c = build()
    h = ex.quasi_static(st, c, INCS, QS, measure_sets=SETS, progress=False, checkpoint_path=path,
                        checkpoint_every_steps=EVERY if path else 0, resume=resume)
    return st, c, h


@pytest.fixture(scope="module")
def reference():
    """The uninterrupted run, and how many advance() calls it makes."""
    calls = [0]
    real = ex.advance

    def counting(*a, **k):
        calls[0] += 1
        return real(*a, **k)

    ex.advance = counting
    try:
        st, c, h = run()
    finally:
        ex.advance = real
    assert all(h.converged)
    return st, c, h, calls[0]


def assert_identical(st, h, ref_st, ref_h):
    # bit for bit: no tolerance, a resumed run repeats the same floating-point operations
    for name in ("u", "v", "stress", "bforce", "E_t", "nu_t", "kn_p", "m_inert", "dc_flags"):
        assert np.array_equal(getattr(st, name), getattr(ref_st, name)), name
    assert (st.steps, st.dt, st.time, st.mass_scaling) == (ref_st.steps, ref_st.dt, ref_st.time,
                                                          ref_st.mass_scaling)
    assert h.to_dict() == ref_h.to_dict()


class Killed(Exception):
    pass


def killing_advance(at_call: int, action):
    real = ex.advance
    calls = [0]

    def adv(*a, **k):
        calls[0] += 1
        if calls[0] == at_call:
            action()
        return real(*a, **k)

    return adv


@pytest.mark.parametrize("which", [0, 1, 2])
def test_run_killed_at_a_random_step_resumes_bit_for_bit(tmp_path, monkeypatch, reference, which):
    ref_st, _, ref_h, n_calls = reference
    # three distinct random chunks (of check_interval steps each) to die in
    at = int(np.random.default_rng(7).choice(np.arange(2, n_calls), 3, replace=False)[which])
    path = tmp_path / "run.npz"

    def die():  # as kill -9: nothing more is written
        raise Killed

    monkeypatch.setattr(ex, "advance", killing_advance(at, die))
    with pytest.raises(Killed):
        run(path)
    monkeypatch.undo()
    assert path.exists()
    done = ckp.read_checkpoint(path)
    assert done.increment_index < len(INCS)  # it really stopped before the end
    print(f"killed in advance call {at} of {n_calls}: {done.increment_index} increments done, "
          f"partial {done.partial}")
    st, _, h = run(path, resume=True)
    assert_identical(st, h, ref_st, ref_h)
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]  # no temporary files left


def test_sigint_writes_a_checkpoint_and_raises_keyboardinterrupt(tmp_path, monkeypatch, reference):
    ref_st, _, ref_h, n_calls = reference
    path = tmp_path / "run.npz"
    # Python's own SIGINT handler, whatever the test process inherited (a shell's background
    # job starts with SIGINT ignored, and an ignored signal is left alone by the run)
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        before = signal.getsignal(signal.SIGINT)
        monkeypatch.setattr(ex, "advance", killing_advance(
            n_calls // 2, lambda: os.kill(os.getpid(), signal.SIGINT)))
        with pytest.raises(KeyboardInterrupt):
            run(path)
        monkeypatch.undo()
        assert signal.getsignal(signal.SIGINT) is before  # the previous handler is back
    finally:
        signal.signal(signal.SIGINT, inherited)
    ck = ckp.read_checkpoint(path)
    assert ck.partial is not None or 0 < ck.increment_index < len(INCS)
    st, _, h = run(path, resume=True)
    assert_identical(st, h, ref_st, ref_h)


DRIVER = '''
import sys
ck = sys.argv[1]
st, c = build()
ex.quasi_static(st, c, INCS, QS, measure_sets=["z1"], progress=False, checkpoint_path=ck,
                checkpoint_every_steps=100)
print("finished")
'''


def slow_advance_script(tmp_path: Path) -> Path:
    # each chunk sleeps a little so the parent can hit the run in the middle
    script = tmp_path / "drive.py"
    script.write_text(SCENE + textwrap.dedent('''
        import time
        _real = ex.advance
        def _slow(*a, **k):
            time.sleep(0.05)
            return _real(*a, **k)
        ex.advance = _slow
    ''') + DRIVER)
    return script


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_subprocess_killed_by_signal_resumes_bit_for_bit(tmp_path, reference, sig):
    ref_st, _, ref_h, _ = reference
    path = tmp_path / "run.npz"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, str(slow_advance_script(tmp_path)), str(path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    t0 = time.monotonic()
    while not path.exists() and proc.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.02)  # the first checkpoint: the run is under way
    time.sleep(float(np.random.default_rng(int(sig)).uniform(0.0, 0.3)))
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert "finished" not in out, "the run ended before the signal: make it slower"
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM, err
        assert "SIGTERM received" in err
    else:
        assert proc.returncode == -signal.SIGKILL
    st, _, h = run(path, resume=True)
    assert_identical(st, h, ref_st, ref_h)


def test_load_checkpoint_rebuilds_every_array(tmp_path, reference):
    ref_st, ref_c, ref_h, _ = reference
    path = ckp.save_checkpoint(tmp_path / "x.npz", ref_st, ref_c, ref_h.checkpoint_dict(),
                               len(INCS))
    st, c, h, k = ckp.load_checkpoint(path)
    assert k == len(INCS)
    for name, val in ((f.name, getattr(ref_st, f.name)) for f in dataclasses.fields(ref_st)):
        if isinstance(val, np.ndarray):
            got = getattr(st, name)
            assert got.dtype == val.dtype and np.array_equal(got, val), name
    assert (st.alpha3d, st.time, st.steps, st.dt, st.mass_scaling) == (
        ref_st.alpha3d, ref_st.time, ref_st.steps, ref_st.dt, ref_st.mass_scaling)
    assert st.material == ref_st.material and st.settings == ref_st.settings
    assert np.array_equal(st.lattice.x0, ref_st.lattice.x0)
    assert sorted(st.lattice.sets) == sorted(ref_st.lattice.sets)
    assert all(np.array_equal(st.lattice.set_area[s], ref_st.lattice.set_area[s])
               for s in ref_st.lattice.set_area)
    assert c.factors == ref_c.factors and sorted(c.loads) == sorted(ref_c.loads)
    assert np.array_equal(c.fixed, ref_c.fixed) and set(c.controls) == set(ref_c.controls)
    assert History.from_checkpoint_dict(h).to_dict() == ref_h.to_dict()
    # the rebuilt state steps on exactly as the original does
    ex.advance(st, 10)
    twin = ckp.read_checkpoint(path).state
    ex.advance(twin, 10)
    assert np.array_equal(st.u, twin.u) and np.array_equal(st.bforce, twin.bforce)


def test_bad_checkpoints_are_one_line_input_errors(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    with pytest.raises(InputError, match="junk.npz"):
        ckp.load_checkpoint(junk)
    with pytest.raises(InputError, match="not found"):
        ckp.load_checkpoint(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(InputError, match="not a dlsm checkpoint"):
        ckp.load_checkpoint(other)


def test_resume_refuses_a_checkpoint_of_another_run(tmp_path):
    path = tmp_path / "run.npz"
    st, c = build()
    ex.quasi_static(st, c, INCS[:1], QS, progress=False, checkpoint_path=path)
    st, c = build()
    with pytest.raises(InputError, match="another quasi-static run"):
        ex.quasi_static(st, c, INCS[:2], QS, progress=False, checkpoint_path=path, resume=True)
    st, c = build(n=4)  # the same run on another lattice
    with pytest.raises(InputError, match="different lattice"):
        ex.quasi_static(st, c, INCS[:1], QS, progress=False, checkpoint_path=path, resume=True)


def test_resume_without_a_checkpoint_starts_afresh(tmp_path, reference):
    ref_st, _, ref_h, _ = reference
    st, _, h = run(tmp_path / "none_yet.npz", resume=True)
    assert_identical(st, h, ref_st, ref_h)


def test_node_lattice_checkpoint_carries_its_cubes(tmp_path):
    # a node lattice's bond weights, cubes and cube pressures travel with the checkpoint, and
    # the rebuilt state steps on bit for bit (the volumetric model: nu 0.45)
    from dlsm.conditions import Conditions
    from dlsm.lattice import cubic_box_lattice
    from dlsm.material.models import ElasticMaterial
    from dlsm.state import EngineSettings, new_state

    lat = cubic_box_lattice((4, 4, 4), 1e-3, boundary="cells")
    st = new_state(lat, ElasticMaterial(1e7, 0.45), 2000.0, EngineSettings())
    c = Conditions(lat)
    c.fix("z0")
    c.pressure("z1", 2e5)
    c.apply(st)
    ex.set_time_step(st)
    ex.advance(st, 30)
    assert st.cubes and np.any(st.cell_p != 0.0)
    path = ckp.save_checkpoint(tmp_path / "n.npz", st, c, None, 0)
    twin = ckp.read_checkpoint(path).state
    for name in ("bond_weight", "cells", "pcell", "volume"):
        assert np.array_equal(getattr(twin.lattice, name), getattr(lat, name)), name
    assert twin.lattice.boundary == "cells"
    ex.advance(st, 10)
    ex.advance(twin, 10)
    for name in ("u", "bforce", "cell_p", "pvol", "stress"):
        assert np.array_equal(getattr(st, name), getattr(twin, name)), name
