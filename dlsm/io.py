"""Results on disk: VTU snapshots (meshio, for ParaView) and a JSON run summary.

Every file is written atomically (temporary file in the same folder, then rename), so a reader
never sees half a file. Fields written to a snapshot (SI, tension positive):
points: current positions x0 + u (m); point data: displacement (m), velocity (m/s),
stress (Pa, 6 comps xx yy zz xy yz xz), sigma1_kpa / sigma3_kpa (compression positive),
E_t (Pa), nu_t, dc_flags, active; cells: one vertex per particle, plus the broken bonds as lines.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from dlsm.bonds import BOND_BROKEN
from dlsm.operations import principal_stresses_kpa


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: Path, write) -> Path:
    """Write ``path`` through ``write(tmp)`` on a temporary file in the same folder, then
    rename it over ``path``: a reader, or a run killed at any moment, sees the old file or the
    new one, never half of one (the temporary file is removed on any exception)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; a result file is as any other
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _snapshot_mesh(state, rows: np.ndarray | None = None):
    """The meshio mesh of a snapshot: every particle, or only ``rows`` (with the broken bonds
    between two of them)."""
    import meshio

    lat = state.lattice
    rows = np.arange(state.n_particles) if rows is None else np.asarray(rows, dtype=np.int64)
    new = np.full(state.n_particles, -1, dtype=np.int64)
    new[rows] = np.arange(rows.size)
    s1, s3 = principal_stresses_kpa(state)
    cells = [("vertex", np.arange(rows.size, dtype=np.int64).reshape(-1, 1))]
    b = np.nonzero(state.bond_state == BOND_BROKEN)[0]
    b = b[(new[state.bond_i[b]] >= 0) & (new[state.bond_j[b]] >= 0)]
    if b.size:
        cells.append(("line", np.stack([new[state.bond_i[b]], new[state.bond_j[b]]], 1)))
    point_data = {
        "displacement": state.u, "velocity": state.v, "stress": state.stress,
        "sigma1_kpa": s1, "sigma3_kpa": s3, "E_t": state.E_t, "nu_t": state.nu_t,
        "dc_flags": state.dc_flags.astype(np.int32), "active": state.active.astype(np.int8),
    }
    cell_data = {"broken_bond": [np.zeros(rows.size, dtype=np.int8)]
                 + ([np.ones(b.size, dtype=np.int8)] if b.size else [])}
    return meshio.Mesh(lat.x0[rows] + state.u[rows], cells,
                       point_data={k: v[rows] for k, v in point_data.items()}, cell_data=cell_data)


def write_snapshot(path: str | Path, state, rows: np.ndarray | None = None) -> Path:
    """One VTU file of the state (see the module docstring for the fields); ``rows``: only
    those particles (a rank's piece of a distributed state)."""
    import meshio

    mesh = _snapshot_mesh(state, rows)
    return atomic_write(Path(path), lambda tmp: meshio.write(tmp, mesh, file_format="vtu"))


_VTK_TYPES = {"float64": "Float64", "int32": "Int32", "int8": "Int8", "int64": "Int64"}


def write_pvtu(path: str | Path, pieces: list[str], state) -> Path:
    """The .pvtu index of VTU pieces (file names relative to ``path``'s folder) written by
    :func:`write_snapshot` from states like ``state``: ParaView opens them as one dataset."""
    mesh = _snapshot_mesh(state, np.zeros(0, dtype=np.int64))
    pd = "".join(f'<PDataArray type="{_VTK_TYPES[str(v.dtype)]}" Name="{k}" '
                 f'NumberOfComponents="{1 if v.ndim == 1 else v.shape[1]}"/>'
                 for k, v in mesh.point_data.items())
    text = ('<?xml version="1.0"?>\n<VTKFile type="PUnstructuredGrid" version="0.1" '
            'byte_order="LittleEndian">\n<PUnstructuredGrid GhostLevel="0">\n'
            f"<PPointData>{pd}</PPointData>\n"
            '<PCellData><PDataArray type="Int8" Name="broken_bond"/></PCellData>\n'
            '<PPoints><PDataArray type="Float64" NumberOfComponents="3"/></PPoints>\n'
            + "".join(f'<Piece Source="{p}"/>\n' for p in pieces)
            + "</PUnstructuredGrid>\n</VTKFile>\n")
    return atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if np.isfinite(f) else str(f)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def run_summary(state, history=None, extra: dict | None = None) -> dict:
    """The facts of a run: sizes, alpha_3D, time step, mass scaling, caps hit, breakage, and
    the quasi-static history (if given). A distributed state's counts are over the ranks
    (each particle and bond counted by its owner). Collective under mpirun."""
    from dlsm.layout import global_sizes, owned

    lay = state.layout
    own = owned(state)
    flags = state.dc_flags[own]

    def count(mask) -> int:
        return int(lay.sum(float(np.count_nonzero(mask))))

    particles, bonds = global_sizes(state)
    out = {
        "particles": particles, "bonds": bonds,
        "active_particles": count(state.active & own),
        "material": type(state.material).__name__,
        "form": state.settings.form, "chi": state.settings.chi,
        "alpha3d_m_inv": state.alpha3d, "alpha_mode": state.settings.alpha_mode,
        "lattice_alpha3d_m_inv": float(state.lattice.alpha3d),
        "dt_s": state.dt, "steps": state.steps, "time_s": state.time,
        "mass_scaling_max": state.mass_scaling,
        "broken_bonds": lay.broken_bonds(state), "fracture": state.settings.fracture,
        "dc_flag_counts": {str(b): count(flags & b) for b in (1, 2, 4, 8)},
    }
    if history is not None:
        out["history"] = history.to_dict()
    if extra:
        out.update(extra)
    return jsonable(out)


def write_summary(path: str | Path, summary: dict) -> Path:
    """The summary as indented JSON, atomically."""
    text = json.dumps(jsonable(summary), indent=2, sort_keys=True)

    def w(tmp):
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
            fh.flush()
            os.fsync(fh.fileno())  # on disk before the rename: a crash leaves old or new

    return atomic_write(Path(path), w)
