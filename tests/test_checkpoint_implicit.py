"""Checkpoints of the implicit quasi-static driver and of explicit dynamic runs: a run stopped
after some increment (SIGTERM at the increment's end, or an exception in the next one, as from
kill -9) and resumed from its checkpoint gives the uninterrupted run's final state and history
bit for bit, on the direct-solve path, on the GMRES + GAMG path (the preconditioner is set up
again with the values the interrupted run had set it up with) and with event-driven fracture."""

import os
import signal

import numpy as np
import pytest

from dlsm import checkpoint as ckp
from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1, DCSettings
from dlsm.solvers import explicit as ex
from dlsm.solvers import implicit as im
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial

from test_implicit_fracture import pulls, weak_section_bar  # noqa: E402
from dlsm.solvers.run import History, Increment

STATE_FIELDS = ("u", "v", "force", "fext", "bforce", "stress", "surface_stress", "E_t", "nu_t",
                "kn_p", "ks_p", "dc_flags", "active", "bond_state", "un_ref", "ainv")


def dc_column():
    """A 3 x 3 x 8 Duncan-Chang column (1 m particles) built in four 2-particle layers under
    gravity, base fixed, each layer placed and then loaded in two half-weight steps."""
    lat = cubic_box_lattice((3, 3, 8), 1.0)
    k = np.round(lat.x0[:, 2] - 0.5).astype(int) // 2
    for layer in range(4):
        lat.sets[f"L{layer}"] = np.flatnonzero(k == layer)
    st = new_state(lat, DCMaterial(TABLE1["I"], DCSettings(nu_cap=0.25)), 2000.0,
                   EngineSettings(), active=np.zeros(lat.n_particles, bool))
    cond = Conditions(lat)
    cond.fix("z0")
    for layer in range(4):
        cond.body_acceleration((0.0, 0.0, -9.81), f"w{layer}", f"L{layer}")
        cond.factors[f"w{layer}"] = 0.0
    incs = [Increment(factors={f"w{layer}": j / 2}, activate=[f"L{layer}"] if j == 1 else [],
                         label=f"L{layer} {j}/2") for layer in range(4) for j in (1, 2)]
    return st, cond, incs


def assert_same(a, b, ha, hb):
    """Bit for bit: every evolving state array and the whole history."""
    for name in STATE_FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert ha.checkpoint_dict() == hb.checkpoint_dict()


def stop_after(monkeypatch, k: int, how: str):
    """Interrupt a run after its k-th increment: ``sigterm`` sends SIGTERM to this process at
    the end of increment k (the driver writes its checkpoint and raises SystemExit(143));
    ``crash`` raises in increment k + 1 before its checkpoint (kill -9: the file of increment k
    stays)."""
    orig = History.append

    def append(hist, *args, **kwargs):
        orig(hist, *args, **kwargs)
        n = len(hist.label)
        if how == "sigterm" and n == k:
            os.kill(os.getpid(), signal.SIGTERM)
        if how == "crash" and n == k + 1:
            raise RuntimeError("simulated kill")

    monkeypatch.setattr(History, "append", append)
    return (SystemExit, RuntimeError)[how == "crash"]


def run_dc(path=None, resume=False, direct_below=6000, matrix_free=None, lag_factor=1.5):
    st, cond, incs = dc_column()
    system = im.LinearSystem(im.LinearSystemSettings(direct_below=direct_below,
                                                     matrix_free=matrix_free,
                                                     lag_factor=lag_factor))
    try:
        hist = im.quasi_static(st, cond, incs, im.ImplicitSettings(tol=1e-7), progress=False,
                               system=system, checkpoint_path=path, resume=resume)
    finally:
        system.close()
    return st, hist, system


@pytest.mark.parametrize("how", ["sigterm", "crash"])
def test_dc_staged_run_resumes_bit_for_bit(tmp_path, monkeypatch, how):
    ref, href, _ = run_dc()
    assert all(href.converged) and len(href.label) == 8
    path = tmp_path / "dc.npz"
    with monkeypatch.context() as m:
        exc = stop_after(m, 3, how)
        with pytest.raises(exc) as info:
            run_dc(path)
    if how == "sigterm":
        assert info.value.code == 128 + signal.SIGTERM
    assert ckp.read_checkpoint(path).increment_index == 3
    st, hist, _ = run_dc(path, resume=True)
    assert_same(st, ref, hist, href)
    # a finished checkpoint: resuming again restores the end state without solving
    st2, hist2, system2 = run_dc(path, resume=True)
    assert system2.preconditioners == 0 and system2.patterns == 0
    assert_same(st2, ref, hist2, href)


@pytest.mark.parametrize("path_", ["assembled", "matrix-free", "matrix-free refreshing"])
@pytest.mark.parametrize("k", [3, 4])
def test_gmres_gamg_run_resumes_bit_for_bit(tmp_path, monkeypatch, path_, k):
    """GMRES + GAMG on every solve (direct_below=0): the preconditioner set up in increment 3
    (layer L1 placed) is reused in increment 4; the resumed run rebuilds that set-up from the
    checkpointed values and reuses it, so its Krylov iterates are the uninterrupted ones. On
    the matrix-free path the preconditioner's values lag (LinearSystem.lag_factor): the
    resumed run also takes over the values it held and whether it was to refresh them
    ("refreshing": lag_factor 0.5, every lagged solve asks for a refresh)."""
    pytest.importorskip("petsc4py")
    kw = dict(direct_below=0, matrix_free=path_ != "assembled",
              lag_factor=0.5 if "refreshing" in path_ else 1.5)
    ref, href, sref = run_dc(**kw)
    assert sref.mode == path_.split()[0]
    if sref.mode == "matrix-free":  # the lagging is exercised
        assert sref.lagged > 0
        assert (sref.value_updates > 0) == ("refreshing" in path_)
    path = tmp_path / "gamg.npz"
    with monkeypatch.context() as m:
        stop_after(m, k, "sigterm")
        with pytest.raises(SystemExit):
            run_dc(path, **kw)
    assert "ls.setup_data" in ckp.read_checkpoint(path).aux
    st, hist, s = run_dc(path, resume=True, **kw)
    assert_same(st, ref, hist, href)


def fracture_run(path=None, resume=False):
    lat, st, c, cross = weak_section_bar(scatter=True)
    incs = pulls(12)
    hist = im.quasi_static(st, c, incs, im.ImplicitSettings(tol=1e-8, max_events=4, max_halvings=2),
                           measure_sets=["x1"], progress=False, checkpoint_path=path,
                           resume=resume)
    return st, hist


def test_fracture_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    ref, href = fracture_run()
    nb = np.cumsum(href.broken)
    k = int(np.argmax(nb > 0)) + 1  # stop right after the first breakage increment
    assert 0 < k < len(href.label) and nb[-1] > nb[k - 1]  # more breaks after the resume
    path = tmp_path / "frac.npz"
    with monkeypatch.context() as m:
        stop_after(m, k, "sigterm")
        with pytest.raises(SystemExit):
            fracture_run(path)
    ck = ckp.read_checkpoint(path)
    assert ck.increment_index == k and "ls.mask" in ck.aux
    st, hist = fracture_run(path, resume=True)
    assert_same(st, ref, hist, href)


def test_implicit_resume_refuses_other_runs(tmp_path):
    path = tmp_path / "dc.npz"
    run_dc(path)
    st, cond, incs = dc_column()
    with pytest.raises(InputError, match="another quasi-static run"):
        im.quasi_static(st, cond, incs[:-1], progress=False, checkpoint_path=path, resume=True)
    with pytest.raises(InputError, match="another quasi-static run"):  # an explicit run's file
        ex.quasi_static(st, cond, incs, progress=False, checkpoint_path=path, resume=True)
    with pytest.raises(InputError, match="resume needs"):
        im.quasi_static(st, cond, incs, progress=False, resume=True)


def dyn_state():
    """A 6 x 3 x 3 elastic bar, x0 end fixed, released from a linear stretch: undamped waves."""
    lat = cubic_box_lattice((6, 3, 3), 0.01)
    st = new_state(lat, ElasticMaterial(1.0e7, 0.2), 1000.0, EngineSettings(chi=0.0))
    cond = Conditions(lat)
    cond.fix("x0")
    st.u[:, 0] = 1e-4 * (lat.x0[:, 0] - lat.x0[:, 0].min())
    return st, cond


def test_dynamic_run_resumes_bit_for_bit(tmp_path, monkeypatch):
    n, every = 700, 50
    ref, cref = dyn_state()
    seen_ref = []
    ex.dynamic(ref, cref, n, every, lambda s: seen_ref.append(s.u.copy()), progress=False)
    path = tmp_path / "dyn.npz"
    seen = []

    def cb(s):
        seen.append(s.u.copy())
        if len(seen) == 7:  # step 350: after the checkpoint of step 300, SIGTERM
            os.kill(os.getpid(), signal.SIGTERM)

    st, cond = dyn_state()
    with pytest.raises(SystemExit):
        ex.dynamic(st, cond, n, every, cb, progress=False, checkpoint_path=path,
                   checkpoint_every_steps=100)
    assert ckp.read_checkpoint(path).partial["done"] == 350  # written at the signal
    st, cond = dyn_state()
    ex.dynamic(st, cond, n, every, lambda s: seen.append(s.u.copy()), progress=False,
               checkpoint_path=path, checkpoint_every_steps=100, resume=True)
    assert st.steps == ref.steps and st.time == ref.time and st.dt == ref.dt
    for name in STATE_FIELDS + ("m_inert",):
        assert np.array_equal(getattr(st, name), getattr(ref, name)), name
    assert np.array_equal(st.extra["v_prev"], ref.extra["v_prev"])
    assert len(seen) == len(seen_ref) and all(np.array_equal(a, b) for a, b in zip(seen, seen_ref))
    with pytest.raises(InputError, match="another run"):
        ex.dynamic(*dyn_state(), n + 1, every, progress=False, checkpoint_path=path, resume=True)
