"""Answers of the implicit solver on the distributed layout (dlsm.solvers.implicit.distributed_system)
for tests/test_distributed_mpi.py, gathered on rank 0: ``serial-cube`` / ``cube``, the
Duncan-Chang cube of distributed_answers.py under the implicit quasi-static driver (pressure ramp,
then a displacement control; trapezoidal scheme); ``serial-notch`` / ``notch``, the notch plate
(linear elastic, the paper's springs, one solve) on the 5 mm node lattice; ``serial-dam`` /
``dam``, the staged dam of its problem file on 4.5 m particles; ``serial-bar`` / ``bar``, the
bar of distributed_answers.py pulled apart, bonds breaking event by event."""

from __future__ import annotations

import sys

import numpy as np

from dlsm.bonds import BOND_BROKEN
from dlsm.layout import SERIAL
from dlsm.solvers import distributed
from dlsm.solvers import implicit as im
from dlsm.state import new_state

# the same problems as the explicit answers (their module beside this one)
sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
import distributed_answers as da  # noqa: E402

# tight (the predictor too: its error moves the corrector's tangent): the comparison is to the
# solvers' tolerance
SETTINGS = im.ImplicitSettings(tol=1e-8, rtol=1e-10, predictor_rtol=1e-10)


def notch():
    """The notch plate's state and conditions as the notch scene builds them (5 mm)."""
    from dlsm.geometry.scenes import notch_plate
    from verification.scenes.notch import notch_state

    return notch_state(notch_plate(), 0.005)


def solve(st, cond, mode):
    """The mode's implicit run; returns (history, measured set). A serial state takes GMRES +
    GAMG on the matrix-free path, as the parts do (an LU of the bar's 1260 unknowns costs 50 ms
    a solve, 338 solves)."""
    from dlsm.solvers.run import Increment

    kw = {"progress": False}
    if st.layout.owned is None:
        kw["system"] = im.LinearSystem(im.LinearSystemSettings(direct_below=0, matrix_free=True))
    if mode == "cube":
        for name in list(cond.factors):
            cond.factors[name] = 0.0
        cond.displacement_control("axial", "z1", 2)
        return im.quasi_static(st, cond, da.shear_increments(), SETTINGS,
                               measure_sets=["z1"], **kw), "z1"
    if mode == "notch":
        return im.quasi_static(st, cond, [Increment(label="load")], SETTINGS,
                               measure_sets=["left"], **kw), "left"
    if mode == "bar":  # pulled apart, event by event
        da.weaken(st)
        L = (da.BAR[0] - 1) * da.BAR_H
        u_max = 1.5 * st.settings.un_star_m / da.BAR_H * L
        incs = [Increment(displacements_m={"pull": u_max * k / 8}) for k in range(1, 9)]
        return im.quasi_static(st, cond, incs, SETTINGS, measure_sets=["x1"], **kw), "x1"
    s = im.ImplicitSettings(tol=1e-8, rtol=1e-10, predictor_rtol=1e-10, scheme="euler")
    return im.quasi_static(st, cond, da.dam()[2], s, measure_sets=["foundation"],
                           **kw), "foundation"


PROBLEMS = ("cube", "notch", "dam", "bar")


def main(out: str, mode: str) -> None:
    """``serial`` / ``ranks``: every problem, one after the other, into one npz (keys
    PROBLEM:FIELD); else one problem (``serial-PROBLEM`` or ``PROBLEM``)."""
    if mode in ("serial", "ranks"):
        answers = {}
        for kind in PROBLEMS:
            answers.update({f"{kind}:{k}": v for k, v in
                            one(kind, serial=mode == "serial").items()})
        if answers:  # rank 0
            np.savez(out, **answers)
        return
    answers = one(mode.removeprefix("serial-"), serial=mode.startswith("serial-"))
    if answers:
        np.savez(out, **answers)


def one(kind: str, serial: bool) -> dict:
    """A problem's answers (on rank 0; empty on the others)."""
    if kind == "cube":
        lat, mat, rho, settings, cond = da.problem()
        st = new_state(lat, mat, rho, settings)
        active = None
    elif kind == "notch":
        st, cond = notch()
        active = None
    elif kind == "bar":
        from dlsm.lattice import cubic_box_lattice
        from dlsm.material.models import ElasticMaterial
        from dlsm.state import EngineSettings

        lat = cubic_box_lattice(da.BAR, da.BAR_H, boundary="cells")
        st = new_state(lat, ElasticMaterial(30.0e9, 0.2), 2500.0,
                       EngineSettings(fracture=True, un_star_m=2.0e-6))
        cond = da.pulled_bar(lat)
        active = None
    else:
        st, cond, _ = da.dam()
        active = st.active
    if serial:
        h, name = solve(st, cond, kind)
        return {"u": st.u, "stress": st.stress, "reaction": np.array(h.reaction[name]),
                "steps": np.array(h.steps), "broken": np.array(h.broken),
                "broken_ids": np.nonzero(st.bond_state == BOND_BROKEN)[0], "size": 1}
    if st.layout is SERIAL:  # a whole lattice on every rank, cut
        run = distributed.local_run(st.lattice, st.material, st.density, st.settings, cond,
                                    active=active)
    else:  # the notch and the dam: each rank's part, built alone as their scene and `dlsm run`
        # build it (bond numbers, not the whole's indices: neither breaks a bond)
        run = distributed.LocalRun(st, cond, st.layout.part, st.layout.bond_ids)
    h, name = solve(run.state, run.cond, kind)
    u = distributed.gather(run, run.state.u)
    s = distributed.gather(run, run.state.stress)
    mine = (run.state.bond_state == BOND_BROKEN) & run.part.owned[run.state.bond_i]
    ids = run.part.comm.tompi4py().gather(run.bonds[mine], root=0)
    if run.part.rank != 0:
        return {}
    return {"u": u, "stress": s, "reaction": np.array(h.reaction[name]), "steps": np.array(h.steps),
            "broken": np.array(h.broken), "broken_ids": np.sort(np.concatenate(ids)),
            "size": run.part.size, "local": run.state.n_particles}


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
