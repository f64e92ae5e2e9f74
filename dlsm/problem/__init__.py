"""Problems as data: a TOML file (``read``) into the neutral description (``spec``), its
geometry (``geometry``) and its run on the lattice (``lattice_run``); the FEM side is
``reference_fem.problem``. The paper's problems that both methods read live in ``paper/``."""

from __future__ import annotations

from pathlib import Path

PAPER = Path(__file__).parent / "paper"


def paper_problem(name: str):
    """The paper's problem ``name`` (``paper/NAME.toml``) as a :class:`dlsm.problem.spec.Problem`."""
    from dlsm.problem.read import read_problem

    return read_problem(PAPER / f"{name}.toml")


def notch_material_and_traction(problem=None) -> tuple[float, float, tuple[float, float, float]]:
    """(E Pa, nu, traction vector Pa on "right") of the notch plate, from its one definition
    (``paper/notch.toml``, or the Problem given): the DLSM scene and the FEM both call this."""
    problem = paper_problem("notch") if problem is None else problem
    mat = problem.materials[0].material
    tr = next(ld for ld in problem.loads if ld.kind == "traction" and ld.group == "right")
    return float(mat.E_pa), float(mat.nu), tuple(tr.value)
