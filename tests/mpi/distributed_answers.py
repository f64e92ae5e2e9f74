"""Answers of the distributed explicit engine (dlsm.solvers.distributed) for
tests/test_distributed_mpi.py: a Duncan-Chang cube on the node lattice under rollers and
unequal face pressures, relaxed a fixed number of steps (no early stop: the comparison is of
one trajectory), displacement and stress gathered on rank 0. The second argument: ``serial``
(the serial engine's own relaxation, dlsm.solvers.explicit.relax), ``cut`` (the whole lattice
on every rank, cut to its part) or ``box`` (each rank builds its part); ``serial-quasi`` and
``quasi``: the quasi-static driver's increments, whole and distributed; ``serial-fracture``
and ``fracture``: a bar pulled apart, bonds breaking; ``serial-dam`` and ``dam``: the staged
dam; ``nonfinite``: one rank's part made non-finite (every rank must raise its message);
``scene``: the bar as a scene runs it (:func:`scene`, the same code serially and on
K ranks); ``checkpointed PATH RESUME``: ``quasi`` checkpointing to PATH (resumed if RESUME is 1);
``implicit-checkpointed PATH K``: the implicit driver on that cube, checkpointing, killed in
increment K + 1 (K > 0), resumed (K = 0) or neither (K = -1)."""

from __future__ import annotations

import sys

import numpy as np

from dlsm.bonds import BOND_ACTIVE
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import TABLE1
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.solvers import distributed, explicit
from dlsm.solvers.run import Increment
from dlsm.state import EngineSettings, new_state

STEPS = 1500  # 30 chunks of 50: the DC tangent and the masses rescaled 30 times


N, H = (9, 7, 8), 0.0025


def conditions(lat):
    """Rollers on x0, y0, z0 and unequal pressures on x1, y1, z1."""
    cond = Conditions(lat)
    for a, face in enumerate(("x0", "y0", "z0")):
        cond.roller(face, a)
    for face, p in (("x1", 2.0e5), ("y1", 3.0e5), ("z1", 6.0e5)):
        cond.pressure(face, p)
    return cond


def problem():
    lat = cubic_box_lattice(N, H, boundary="cells")
    return lat, DCMaterial(TABLE1["I"]), 2000.0, EngineSettings(), conditions(lat)


def shear_increments():
    """The pressures ramped up in 2 increments with z1 held by its displacement control, then 2
    increments moving z1 in with the lateral pressures held."""
    incs = [Increment(factors={f"pressure:{f}": j / 2 for f in ("x1", "y1", "z1")}) for j in (1, 2)]
    incs += [Increment(factors={"pressure:z1": 0.0}, displacements_m={"axial": -2e-5 * k})
             for k in range(1, 3)]
    return incs


# the cube's relaxation: the checks compare trajectories (serial and parts, interrupted and
# not), which any tolerance shows; 1e-3 keeps them short
QUASI = explicit.QuasiStaticSettings(tol=1e-3, max_steps=6000, ramp_steps=100)


def quasi_static(st, cond, **checkpoint):
    """The explicit quasi-static driver (trapezoidal DC scheme: two phases per increment, the
    tangent updated between them) on a state, whole or a part, with measured sets; the
    ``checkpoint`` arguments go to the driver."""
    for name in list(cond.factors):
        cond.factors[name] = 0.0
    cond.displacement_control("axial", "z1", 2)
    return explicit.quasi_static(st, cond, shear_increments(), QUASI, measure_sets=["z1", "x1"],
                                 progress=False, **checkpoint)


def checkpointed(out: str, path: str, resume: str) -> None:
    """The quasi-static driver on the cut cube (as ``quasi``) checkpointing every 100 steps to
    ``path`` (each rank its own file), resumed from there if ``resume`` is "1"; each rank
    writes its process id to OUT.pidR, rank 0 the gathered displacements to OUT."""
    import os

    lat, mat, rho, settings, cond = problem()
    run = distributed.local_run(lat, mat, rho, settings, cond)
    with open(f"{out}.pid{run.part.rank}", "w") as fh:  # for the test to signal this rank
        fh.write(str(os.getpid()))
    quasi_static(run.state, run.cond, checkpoint_path=path, checkpoint_every_steps=100,
                 resume=resume == "1")
    u = distributed.gather(run, run.state.u)
    if run.part.rank == 0:
        np.savez(out, u=u, size=run.part.size)


def implicit_checkpointed(out: str, path: str, crash_after: str) -> None:
    """The implicit driver on the cut cube (``quasi``'s increments, the distributed system)
    checkpointing to ``path`` after every increment; ``crash_after`` k > 0: an exception in
    increment k + 1 before its checkpoint (kill -9: the files of increment k stay); 0: resumed
    from ``path``; -1: neither. Rank 0 writes the gathered displacements and stresses to OUT."""
    from dlsm.solvers import implicit
    from dlsm.solvers.run import History

    k = int(crash_after)
    if k > 0:
        orig = History.append

        def append(hist, *args, **kwargs):
            orig(hist, *args, **kwargs)
            if len(hist.label) == k + 1:
                raise RuntimeError("simulated kill")

        History.append = append
    lat, mat, rho, settings, cond = problem()
    run = distributed.local_run(lat, mat, rho, settings, cond)
    for name in list(run.cond.factors):
        run.cond.factors[name] = 0.0
    run.cond.displacement_control("axial", "z1", 2)
    implicit.quasi_static(run.state, run.cond, shear_increments(),
                          implicit.ImplicitSettings(tol=1e-6), measure_sets=["z1"],
                          progress=False, checkpoint_path=path if k >= 0 else None,
                          resume=k == 0)
    u, stress = distributed.gather(run, run.state.u), distributed.gather(run, run.state.stress)
    if run.part.rank == 0:
        np.savez(out, u=u, stress=stress, size=run.part.size)


def pulled_bar(lat):
    """A linear-elastic bar (x long) on rollers at x0, y0, z0, x1 under displacement control."""
    cond = Conditions(lat)
    for a, face in enumerate(("x0", "y0", "z0")):
        cond.roller(face, a)
    cond.displacement_control("pull", "x1", 0)
    return cond


BAR, BAR_H = (14, 5, 6), 0.0025


def weaken(st) -> None:
    """u_n* halved for the bonds across x = 5.5 h next to y = 0: the crack starts there, at the
    bottom (the bar then bends open), between the two ghost layers of the second rank (PETSc
    splits the bar's 14 nodes along x into 7 + 7), and runs through the section."""
    mid = 0.5 * (st.lattice.x0[st.bond_i] + st.lattice.x0[st.bond_j]) / BAR_H
    st.un_star[(np.abs(mid[:, 0] - 5.5) < 0.01) & (mid[:, 1] < 1.01)] *= 0.5


def pieces(st) -> np.ndarray:
    """(B,) the intact bonds but those across x = 3.5 h and x = 11.5 h: the bar in three pieces,
    the middle one (nodes 4-11) on both ranks (7 + 7 along x), its least node (4) beyond the
    second rank's ghost layers (nodes 5, 6): that rank learns the label by the exchange."""
    mid = 0.5 * (st.lattice.x0[st.bond_i, 0] + st.lattice.x0[st.bond_j, 0]) / BAR_H
    cut = (np.abs(mid - 3.5) < 0.01) | (np.abs(mid - 11.5) < 0.01)
    return (st.bond_state == BOND_ACTIVE) & ~cut


def bar_loading(st) -> tuple[list[Increment], explicit.QuasiStaticSettings]:
    """The bar's 8 increments to 1.5 times the strain at which a bond along x breaks (u_n* / h),
    and the driver's settings."""
    u_max = 1.5 * st.settings.un_star_m / BAR_H * (BAR[0] - 1) * BAR_H
    incs = [Increment(displacements_m={"pull": u_max * k / 8}) for k in range(1, 9)]
    return incs, explicit.QuasiStaticSettings(tol=1e-5, max_steps=3000, ramp_steps=100)


def fracture(st, cond):
    """The bar pulled in its increments (:func:`bar_loading`), the weakened plane first
    (:func:`weaken`)."""
    weaken(st)
    incs, qs = bar_loading(st)
    return explicit.quasi_static(st, cond, incs, qs, measure_sets=["x1"], progress=False)


def dam():
    """The paper's staged dam (dlsm/problem/paper/dam-settlement.toml) on 4.5 m particles: its
    state, conditions and ten layers' increments as `dlsm run` builds them (under mpirun each
    rank's part, built alone)."""
    from dataclasses import replace

    from dlsm.problem import paper_problem
    from dlsm.problem.lattice_run import build

    p = paper_problem("dam-settlement")
    p = replace(p, sizes=replace(p.sizes, particle_m=dict.fromkeys(p.sizes.particle_m, 4.5)))
    st, cond, incs, _, _ = build(p, "test")
    return st, cond, incs


def staged(st, cond, incs):
    """The dam's layers by the explicit quasi-static driver, the foundation's reaction measured."""
    qs = explicit.QuasiStaticSettings(tol=1e-3, max_steps=4000, ramp_steps=100, dc_scheme="euler")
    return explicit.quasi_static(st, cond, incs, qs, measure_sets=["foundation"], progress=False)


def scene() -> dict:
    """The bar pulled apart as a verification scene runs it: a whole state (weakened after it
    was built), one ``solve`` call per increment; under mpirun ``solve`` cuts it into parts."""
    from dlsm.solvers.solve import solve

    lat = cubic_box_lattice(BAR, BAR_H, boundary="cells")
    st = new_state(lat, ElasticMaterial(30.0e9, 0.2), 2500.0,
                   EngineSettings(fracture=True, un_star_m=2.0e-6))
    cond = pulled_bar(lat)
    weaken(st)
    incs, qs = bar_loading(st)
    broken, reaction = [], []
    for inc in incs:
        h = solve(st, cond, [inc], "explicit", explicit_settings=qs, measure_sets=["x1"],
                  progress=False)
        broken += h.broken
        reaction += h.reaction["x1"]
    part = st.__dict__.get("_local_run")
    return {"u": st.u, "bond_state": st.bond_state, "broken": np.array(broken),
            "reaction": np.array(reaction),
            "local": st.n_particles if part is None else part.state.n_particles}


def main(out: str, mode: str, *extra: str) -> None:
    if mode == "scene":
        from mpi4py import MPI

        a = scene()
        if MPI.COMM_WORLD.rank == 0:
            np.savez(out, size=MPI.COMM_WORLD.size, **a)
        return
    if mode == "implicit-checkpointed":
        return implicit_checkpointed(out, *extra)
    if mode == "checkpointed":
        checkpointed(out, *extra)
        return
    if mode in ("serial-dam", "dam"):
        st, cond, incs = dam()
        if mode == "serial-dam":
            h = staged(st, cond, incs)
            np.savez(out, u=st.u, stress=st.stress, reaction=np.array(h.reaction["foundation"]),
                     steps=np.array(h.steps), size=1)
            return
        run = distributed.LocalRun(st, cond, st.layout.part, st.layout.bond_ids)
        h = staged(run.state, run.cond, incs)
        u = distributed.gather(run, run.state.u)
        s = distributed.gather(run, run.state.stress)
        if run.part.rank == 0:
            np.savez(out, u=u, stress=s, reaction=np.array(h.reaction["foundation"]),
                     steps=np.array(h.steps), size=run.part.size, local=run.state.n_particles)
        return
    if mode in ("serial-fracture", "fracture"):
        mat, settings = ElasticMaterial(30.0e9, 0.2), EngineSettings(fracture=True, un_star_m=2.0e-6)
        if mode == "serial-fracture":
            lat = cubic_box_lattice(BAR, BAR_H, boundary="cells")
            st = new_state(lat, mat, 2500.0, settings)
            h = fracture(st, pulled_bar(lat))
            np.savez(out, u=st.u, broken=np.array(h.broken), reaction=np.array(h.reaction["x1"]),
                     labels=distributed.component_labels(st, pieces(st)), size=1)
            return
        run = distributed.box_run(BAR, BAR_H, "cells", mat, 2500.0, settings, pulled_bar)
        h = fracture(run.state, run.cond)
        u = distributed.gather(run, run.state.u)
        st = run.state  # the pieces left, labelled over the ranks
        labels = distributed.gather(run, distributed.component_labels(st, pieces(st)))
        if run.part.rank == 0:
            np.savez(out, u=u, broken=np.array(h.broken), reaction=np.array(h.reaction["x1"]),
                     labels=labels,
                     size=run.part.size, local=run.state.n_particles)
        return
    lat, mat, rho, settings, cond = problem()
    if mode == "serial-quasi":
        st = new_state(lat, mat, rho, settings)
        h = quasi_static(st, cond)
        np.savez(out, u=st.u, stress=st.stress, reaction=np.array(h.reaction["z1"]),
                 mean_u=np.array(h.mean_u["x1"]), steps=np.array(h.steps), size=1)
        return
    if mode == "quasi":
        run = distributed.local_run(lat, mat, rho, settings, cond)
        h = quasi_static(run.state, run.cond)
        u = distributed.gather(run, run.state.u)
        s = distributed.gather(run, run.state.stress)
        if run.part.rank == 0:
            np.savez(out, u=u, stress=s, reaction=np.array(h.reaction["z1"]),
                     mean_u=np.array(h.mean_u["x1"]), steps=np.array(h.steps), size=run.part.size,
                     local=run.state.n_particles)
        return
    if mode == "serial":
        st = new_state(lat, mat, rho, settings)
        cond.apply(st)
        explicit.scale_masses(st)
        explicit.relax(st, 1e-30, STEPS, rescale_masses=True)  # no early stop
        np.savez(out, u=st.u, stress=st.stress, size=1)
        return
    if mode == "nonfinite":  # the last rank's part goes non-finite: every rank must raise
        from mpi4py import MPI

        run = distributed.box_run(N, H, "cells", mat, rho, settings, conditions)
        if run.part.rank == run.part.size - 1:  # an owned particle (a ghost's copy is overwritten)
            own = np.nonzero(run.part.owned)[0]
            run.state.u[own[own.size // 2], 1] = np.nan
        try:
            distributed.relax(run, 1e-30, 200)
            msg = "no error"
        except FloatingPointError as exc:
            msg = str(exc)
        got = MPI.COMM_WORLD.gather(msg, root=0)
        if run.part.rank == 0:
            np.savez(out, messages=np.array(got), size=run.part.size)
        return
    if mode == "box":  # each rank builds its part of the box
        run = distributed.box_run(N, H, "cells", mat, rho, settings, conditions)
    else:  # the whole lattice on every rank, then cut
        run = distributed.local_run(lat, mat, rho, settings, cond)
    # a tolerance no run reaches, so every run takes STEPS steps
    distributed.relax(run, 1e-30, STEPS)
    distributed.write_pvtu(run.state, out.replace(".npz", "_state.pvtu"))  # one piece per rank
    u = distributed.gather(run, run.state.u)
    s = distributed.gather(run, run.state.stress)
    if run.part.rank == 0:
        np.savez(out, u=u, stress=s, size=run.part.size, local=run.state.n_particles)


if __name__ == "__main__":
    main(*sys.argv[1:])
