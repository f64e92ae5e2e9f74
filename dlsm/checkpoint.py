"""Checkpoints of explicit and implicit runs: everything a run needs to continue, bit for bit,
in one .npz.

A checkpoint holds
- every array and scalar of the :class:`dlsm.state.State` (u, v, force, fext, masses, strain,
  stress, surface stress, E_t, nu_t, spring constants, DC flags, active, least-squares
  inverses, restraints, bond forces and states, u_n references, time, steps, dt, mass scaling,
  ndarray entries of ``State.extra``), bit-exact (raw float64 arrays, no text round trip);
- the lattice (positions, volumes, bonds, CSR lists, sets with areas and normals), the
  material and the engine settings, so :func:`load_checkpoint` rebuilds a complete State
  without the scene;
- the :class:`dlsm.conditions.Conditions` (restraints, prescribed velocities, loads, load
  factors, displacement controls) and the quasi-static run's history so far (as the exact
  JSON of :meth:`dlsm.solvers.run.History.checkpoint_dict`);
- ``increment_index``: the number of finished increments, and ``partial``: where the
  unfinished one stopped (None at a stage boundary), plus ``meta`` (which run wrote it);
- ``aux``: what a solver carries besides the state (the implicit driver's linear-system state:
  sticky matrix mask, preconditioner set-up values, counters; see
  :meth:`dlsm.solvers.implicit.LinearSystem.checkpoint_state`), ndarray values stored raw,
  the rest as JSON.

Written atomically (:func:`dlsm.io.atomic_write`: temporary file in the same folder, fsync, then
``os.replace``), so a kill at any moment leaves the previous checkpoint or the new one, never a
half-written file. Units as in the State (SI, tension positive).
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dlsm.conditions import Conditions, Load
from dlsm.errors import InputError
from dlsm.io import atomic_write
from dlsm.lattice import Lattice
from dlsm.material.duncan_chang import N_PACKED, DCParams, DCSettings
from dlsm.material.models import DCMaterial, ElasticMaterial, Zoned
from dlsm.state import EngineSettings, State

FORMAT = "dlsm-checkpoint-2"  # 2: the volumetric term (kv_p, pvol, vscale)

# State scalars kept as 0-d arrays (exact binary values)
_STATE_SCALARS = ("alpha3d", "time", "steps", "dt", "mass_scaling")
_LATTICE_ARRAYS = ("x0", "volume", "radius", "bond_i", "bond_j", "l0", "n0", "nbr_ptr",
                   "nbr_idx", "nbr_bond", "region")
# lattice arrays written since the node lattice (absent: the paper's lattice, Lattice defaults)
_LATTICE_OPTIONAL = ("bond_weight", "cells", "pcell", "cell_fraction")


@dataclass
class Checkpoint:
    """What :func:`read_checkpoint` returns (see the module docstring)."""

    state: object
    conditions: Conditions
    history: dict | None  # History.checkpoint_dict() of the run, None for a dynamic run
    increment_index: int
    partial: dict | None = None
    meta: dict = field(default_factory=dict)
    aux: dict = field(default_factory=dict)


# -- material as JSON ------------------------------------------------------
def material_to_dict(material) -> dict:
    if isinstance(material, ElasticMaterial):
        return {"type": "elastic", "E_pa": float(material.E_pa), "nu": float(material.nu)}
    if isinstance(material, DCMaterial):
        return {"type": "duncan-chang", "params": dataclasses.asdict(material.params),
                "settings": dataclasses.asdict(material.settings)}
    if isinstance(material, Zoned):
        return {"type": "zoned", "groups": list(material.groups),
                "materials": [material_to_dict(m) for m in material.materials]}
    raise InputError(f"checkpoint: cannot store material {material!r}")


def material_from_dict(d: dict):
    if d["type"] == "elastic":
        return ElasticMaterial(d["E_pa"], d["nu"])
    if d["type"] == "zoned":
        return Zoned(tuple(d["groups"]), tuple(material_from_dict(m) for m in d["materials"]))
    return DCMaterial(DCParams(**d["params"]), DCSettings(**d["settings"]))


def _state_array_names(state) -> list[str]:
    return [f.name for f in dataclasses.fields(state)
            if isinstance(getattr(state, f.name), np.ndarray)]


# -- writing ----------------------------------------------------------------------------------
def save_checkpoint(path: str | Path, state, conditions: Conditions, history: dict | None,
                    increment_index: int, partial: dict | None = None,
                    meta: dict | None = None, aux: dict | None = None) -> Path:
    """Write a checkpoint of ``state`` (a :class:`dlsm.state.State`), ``conditions``, the
    ``history`` (:meth:`dlsm.solvers.run.History.checkpoint_dict`, exact JSON) and
    ``increment_index`` (finished increments) to ``path`` (.npz), atomically. ``partial``: JSON-able description of where an
    unfinished increment stopped; ``meta``: JSON-able facts about the run that wrote it;
    ``aux``: a solver's own state, name -> ndarray (stored raw, bit-exact) or JSON-able value.
    ``history`` may be None (a dynamic run)."""
    arrays: dict[str, np.ndarray] = {}
    for name in _state_array_names(state):
        arrays[f"state.{name}"] = getattr(state, name)
    for name in _STATE_SCALARS:
        v = getattr(state, name)
        arrays[f"scalar.{name}"] = np.array(v, dtype=np.int64 if name == "steps" else np.float64)
    extra_arrays = sorted(k for k, v in state.extra.items() if isinstance(v, np.ndarray))
    extra_json = {k: v for k, v in state.extra.items() if not isinstance(v, np.ndarray)}
    for i, k in enumerate(extra_arrays):
        arrays[f"extra.{i}"] = state.extra[k]
    lat: Lattice = state.lattice
    for name in _LATTICE_ARRAYS:
        arrays[f"lattice.{name}"] = getattr(lat, name)
    for name in _LATTICE_OPTIONAL:
        arrays[f"lattice.{name}"] = getattr(lat, name)
    set_names = sorted(lat.sets)
    for i, k in enumerate(set_names):
        arrays[f"lattice.set.{i}"] = lat.sets[k]
        if k in lat.set_area:
            arrays[f"lattice.set_area.{i}"] = lat.set_area[k]
        if k in lat.set_normal:
            arrays[f"lattice.set_normal.{i}"] = lat.set_normal[k]
    arrays["cond.fixed"] = conditions.fixed
    arrays["cond.v_presc"] = conditions.v_presc
    load_names = list(conditions.loads)
    for i, k in enumerate(load_names):
        arrays[f"cond.load_idx.{i}"] = conditions.loads[k].idx
        arrays[f"cond.load_value.{i}"] = conditions.loads[k].value
    control_names = list(conditions.controls)
    for i, k in enumerate(control_names):
        arrays[f"cond.control_idx.{i}"] = conditions.controls[k][0]
    aux = aux or {}
    aux_arrays = sorted(k for k, v in aux.items() if isinstance(v, np.ndarray))
    for i, k in enumerate(aux_arrays):
        arrays[f"aux.{i}"] = aux[k]
    header = {
        "format": FORMAT,
        "increment_index": int(increment_index),
        "partial": partial,
        "meta": meta or {},
        "material": material_to_dict(state.material),
        "settings": dataclasses.asdict(state.settings),
        "extra_arrays": extra_arrays,
        "extra_json": extra_json,
        "lattice": {"spacing": float(lat.spacing), "alpha3d": float(lat.alpha3d),
                    "plane_axis": lat.plane_axis, "boundary": lat.boundary, "sets": set_names,
                    "area": [k in lat.set_area for k in set_names],
                    "normal": [k in lat.set_normal for k in set_names]},
        "conditions": {"loads": [[k, bool(conditions.loads[k].per_mass)] for k in load_names],
                       "factors": {k: float(v) for k, v in conditions.factors.items()},
                       "controls": [[k, int(conditions.controls[k][1])] for k in control_names]},
        "history": history,
        "aux_arrays": aux_arrays,
        "aux_json": {k: v for k, v in aux.items() if not isinstance(v, np.ndarray)},
    }
    arrays["header"] = np.array(json.dumps(header))

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())

    return atomic_write(Path(path), write)


# -- reading ----------------------------------------------------------------------------------
def _read(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        header = json.loads(str(arrays["header"])) if "header" in arrays else {}
    except FileNotFoundError:
        raise InputError("checkpoint file not found", path=str(path)) from None
    except Exception as exc:  # not a zip, truncated, pickled data, bad JSON ...
        raise InputError(f"not a readable checkpoint ({type(exc).__name__}: {exc})",
                         path=str(path)) from None
    if header.get("format") != FORMAT:
        raise InputError(f"not a dlsm checkpoint (format {header.get('format')!r}, want {FORMAT})",
                         path=str(path))
    return header, arrays


def _lattice(header: dict, a: dict[str, np.ndarray]) -> Lattice:
    h = header["lattice"]
    sets, area, normal = {}, {}, {}
    for i, k in enumerate(h["sets"]):
        sets[k] = a[f"lattice.set.{i}"]
        if h["area"][i]:
            area[k] = a[f"lattice.set_area.{i}"]
        if h["normal"][i]:
            normal[k] = a[f"lattice.set_normal.{i}"]
    return Lattice(**{n: a[f"lattice.{n}"] for n in _LATTICE_ARRAYS}, spacing=h["spacing"],
                   **{n: a.get(f"lattice.{n}") for n in _LATTICE_OPTIONAL},
                   alpha3d=h["alpha3d"], sets=sets, set_area=area, set_normal=normal,
                   plane_axis=h["plane_axis"], boundary=h.get("boundary", "paper"))


def _conditions(header: dict, a: dict[str, np.ndarray], lattice: Lattice) -> Conditions:
    h = header["conditions"]
    c = Conditions(lattice, fixed=a["cond.fixed"].copy(), v_presc=a["cond.v_presc"].copy())
    for i, (name, per_mass) in enumerate(h["loads"]):
        c.loads[name] = Load(name, a[f"cond.load_idx.{i}"], a[f"cond.load_value.{i}"], per_mass)
    c.factors = dict(h["factors"])
    for i, (name, comp) in enumerate(h["controls"]):
        c.controls[name] = (a[f"cond.control_idx.{i}"], int(comp))
    return c


def read_checkpoint(path: str | Path) -> Checkpoint:
    """Everything in a checkpoint, with a complete new State (its own lattice)."""
    header, a = _read(path)
    lat = _lattice(header, a)
    kw = {k[len("state."):]: v for k, v in a.items() if k.startswith("state.")}
    kw.pop("bgeo", None)  # written when the state held a copy of the lattice's bond geometry
    kw.setdefault("bond_w", lat.bond_weight)  # written before bond weights: all 1
    kw.setdefault("cell_p", np.zeros(lat.cells.shape[0]))
    kw.setdefault("zone", np.zeros(lat.n_particles, dtype=np.int32))  # written before zones
    kw["packed"] = np.atleast_2d(kw["packed"])
    if kw["packed"].shape[1] < N_PACKED:  # written before the elastic-zone slots: a DC row
        kw["packed"] = np.pad(kw["packed"], ((0, 0), (0, N_PACKED - kw["packed"].shape[1])))
    for name in _STATE_SCALARS:
        v = a[f"scalar.{name}"]
        kw[name] = int(v) if name == "steps" else float(v)
    extra = dict(header["extra_json"])
    for i, k in enumerate(header["extra_arrays"]):
        extra[k] = a[f"extra.{i}"]
    st = State(lattice=lat, material=material_from_dict(header["material"]),
               settings=EngineSettings(**header["settings"]), extra=extra, **kw)
    st.refresh_geometry()  # the derived geometry (surface tables, live codes) of its bonds
    hist = header["history"]
    aux = dict(header.get("aux_json", {}))
    for i, k in enumerate(header.get("aux_arrays", [])):
        aux[k] = a[f"aux.{i}"]
    return Checkpoint(st, _conditions(header, a, lat), hist, int(header["increment_index"]),
                      header["partial"], header["meta"], aux)


def load_checkpoint(path: str | Path):
    """(state, conditions, history, increment_index) from a checkpoint written by
    :func:`save_checkpoint`; the state carries its own rebuilt lattice."""
    ck = read_checkpoint(path)
    return ck.state, ck.conditions, ck.history, ck.increment_index


def restore_into(state, conditions: Conditions, ck: Checkpoint) -> None:
    """Copy a checkpoint into a run's own (freshly built) state and conditions, in place, so
    that references the caller holds see the restored values. The lattice, material and
    engine settings must be those the checkpoint was written with (InputError otherwise)."""
    src = ck.state
    if material_to_dict(state.material) != material_to_dict(src.material):
        raise InputError("checkpoint: written with a different material than this run's")
    if dataclasses.asdict(state.settings) != dataclasses.asdict(src.settings):
        raise InputError("checkpoint: written with different engine settings than this run's")
    lat, slat = state.lattice, src.lattice
    if not (lat.x0.shape == slat.x0.shape and np.array_equal(lat.x0, slat.x0)
            and np.array_equal(lat.bond_i, slat.bond_i) and np.array_equal(lat.bond_j, slat.bond_j)):
        raise InputError("checkpoint: written for a different lattice than this run's")
    for name in _state_array_names(state):
        dst, val = getattr(state, name), getattr(src, name)
        if dst.shape != val.shape or dst.dtype != val.dtype:
            raise InputError(f"checkpoint: array {name} is {val.dtype}{val.shape}, this run "
                             f"has {dst.dtype}{dst.shape}")
        np.copyto(dst, val)
    state.refresh_geometry()  # the derived entry codes follow the restored bond states
    for name in _STATE_SCALARS:
        setattr(state, name, getattr(src, name))
    state.extra.clear()
    state.extra.update({k: (v.copy() if isinstance(v, np.ndarray) else v)
                        for k, v in src.extra.items()})
    c = ck.conditions
    if conditions.fixed.shape != c.fixed.shape:
        raise InputError("checkpoint: conditions for a different lattice than this run's")
    np.copyto(conditions.fixed, c.fixed)
    np.copyto(conditions.v_presc, c.v_presc)
    conditions.loads = dict(c.loads)
    conditions.factors = dict(c.factors)
    conditions.controls = dict(c.controls)
