"""Read a problem file (TOML) into a :class:`dlsm.problem.spec.Problem`.

Every problem is an InputError of one line naming the file, the key and what was wrong: an
unknown key, a missing one, a value of the wrong type or out of its range, a material without
data. Paths in the file resolve relative to the file. A file is data: nothing in it runs code
(a gmsh ``.geo`` that can run commands is refused where the geometry is built,
``dlsm.problem.geometry``). Keys: docs/problem_files.md.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from dlsm.errors import InputError
from dlsm.material.duncan_chang import DCSettings
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.problem.spec import (
    AXES, LEVELS, FaceBox, Geometry, LevelSizes, Load, MaterialZone, Problem, Region, Restraint,
    Stage,
)

GEOMETRY_KINDS = ("slice", "box", "scene", "file")
LOAD_KINDS = ("gravity", "traction", "pressure", "acceleration")
DENSITY_RANGE = (100.0, 30000.0)  # kg/m^3: catches t/m^3 (2.1) and g/cm^3 slips


class _Table:
    """One TOML table being read: each key is taken once; :meth:`done` refuses the rest."""

    def __init__(self, data: Any, where: str, path: str):
        if not isinstance(data, dict):
            raise InputError(f"{where or 'the file'} must be a table", path=path)
        self.data = dict(data)
        self.where = where
        self.path = path

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def fail(self, k: str, msg: str) -> InputError:
        return InputError(f"{self.key(k)}: {msg}", path=self.path)

    def has(self, k: str) -> bool:
        return k in self.data

    def take(self, k: str, kind: type | tuple, default: Any = ...) -> Any:
        if k not in self.data:
            if default is ...:
                raise self.fail(k, "missing")
            return default
        v = self.data.pop(k)
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kinds) or (isinstance(v, bool) and bool not in kinds):
            names = " or ".join(t.__name__ for t in kinds)
            raise self.fail(k, f"must be {names}, got {v!r}")
        return v

    def number(self, k: str, lo: float, hi: float, default: Any = ..., unit: str = "",
               open_lo: bool = False) -> float:
        if k not in self.data and default is not ...:
            return default
        v = self.take(k, float)
        if not math.isfinite(v) or v > hi or v < lo or (open_lo and v == lo):
            br = "(" if open_lo else "["
            raise self.fail(k, f"{v:g} {unit} out of range {br}{lo:g}, {hi:g}]".replace("  ", " "))
        return v

    def table_of(self, k: str, v: dict) -> "_Table":
        """An already taken value ``v`` of key ``k`` read as a table."""
        return _Table(v, self.key(k), self.path)

    def table(self, k: str, default: Any = ...) -> "_Table":
        return _Table(self.take(k, dict, {} if default is not ... else ...), self.key(k), self.path)

    def tables(self, k: str) -> list["_Table"]:
        v = self.take(k, list, [])
        return [_Table(t, f"{self.key(k)}[{i + 1}]", self.path) for i, t in enumerate(v)]

    def done(self) -> None:
        if self.data:
            extra = sorted(self.data)[0]
            raise self.fail(extra, "unknown key")


def _point(t: _Table, k: str, v: Any, dims: tuple[int, ...]) -> tuple[float, ...]:
    if not (isinstance(v, list) and len(v) in dims
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
        raise t.fail(k, f"must be a list of {' or '.join(map(str, dims))} numbers (m), got {v!r}")
    return tuple(float(x) for x in v)


def _path(t: _Table, k: str, base: Path, suffixes: tuple[str, ...]) -> Path:
    p = (base / t.take(k, str)).resolve()
    if p.suffix.lower() not in suffixes:
        raise t.fail(k, f"expected a {' or '.join(suffixes)} file, got {p.name}")
    if not p.is_file():
        raise t.fail(k, f"no such file {p}")
    return p


def _geometry(t: _Table, base: Path) -> Geometry:
    kind = t.take("kind", str)
    if kind not in GEOMETRY_KINDS:
        raise t.fail("kind", f"must be one of {', '.join(GEOMETRY_KINDS)}, got {kind!r}")
    if kind == "slice":
        regions = []
        for r in t.tables("region"):
            name = r.take("name", str)
            pts = r.take("outline", list)
            if len(pts) < 3:
                raise r.fail("outline", "needs three or more [x, y] points")
            regions.append(Region(name, tuple(_point(r, "outline", p, (2,)) for p in pts)))
            r.done()
        if not regions:
            raise t.fail("region", "a slice needs at least one [[geometry.region]]")
        faces = []
        for f in t.tables("face"):
            name = f.take("name", str)
            box = f.take("box", list)
            if len(box) != 2:
                raise f.fail("box", "must be [[x_lo, y_lo], [x_hi, y_hi]]")
            faces.append(FaceBox(name, _point(f, "box", box[0], (2,)), _point(f, "box", box[1], (2,))))
            f.done()
        g = Geometry("slice", tuple(regions), tuple(faces), plane_axis=2)
    elif kind == "box":
        size = t.take("size", list)
        g = Geometry("box", size=_point(t, "size", size, (3,)))
        if min(g.size) <= 0:
            raise t.fail("size", f"lengths must be > 0, got {list(g.size)}")
    elif kind == "scene":
        from dlsm.geometry.scenes import SCENES

        scene = t.take("scene", str)
        if scene not in SCENES:
            raise t.fail("scene", f"unknown built-in scene {scene!r} (known: {', '.join(SCENES)})")
        params = t.take("params", dict, {})
        g = Geometry("scene", scene=scene, params=params)
    else:
        path = _path(t, "path", base, (".geo", ".msh"))
        axis = t.take("plane_axis", str, "")
        if axis and axis not in AXES:
            raise t.fail("plane_axis", f"must be x, y or z, got {axis!r}")
        g = Geometry("file", path=path, plane_axis=AXES[axis] if axis else None)
    t.done()
    return g


def _sizes(t: _Table) -> LevelSizes:
    out = {}
    for k in ("particle_size", "mesh_size"):
        lv = t.table(k)
        out[k] = {}
        for level in LEVELS:
            out[k][level] = lv.number(level, 0.0, 1e4, unit="m", open_lo=True)
        lv.done()
    deg = t.take("fem_degree", (int, dict), 2)  # one degree, or one per level
    if isinstance(deg, int):
        deg = dict.fromkeys(LEVELS, deg)
    else:
        d = t.table_of("fem_degree", deg)
        deg = {level: d.take(level, int) for level in LEVELS}
        d.done()
    for level, k in deg.items():
        if k not in (1, 2):
            raise t.fail("fem_degree", f"must be 1 or 2, got {k} ({level})")
    t.done()
    return LevelSizes(out["particle_size"], out["mesh_size"], deg)


def _dc_settings(t: _Table) -> DCSettings:
    s = t.table("settings", default={})
    kw = {}
    for k in ("sigma3_floor_kpa", "nu_cap", "nu_star"):
        if s.has(k):
            kw[k] = s.number(k, 0.0, 1e5)
    s.done()
    try:
        return DCSettings(**kw)
    except InputError as exc:
        raise t.fail("settings", str(exc)) from None


def _material(t: _Table, base: Path) -> MaterialZone:
    groups = t.take("groups", list)
    if not groups or not all(isinstance(g, str) for g in groups):
        raise t.fail("groups", "must be a list of 3-D group names")
    model = t.take("model", str)
    source, data_path = "", None
    if model == "elastic":
        E = t.number("E", 0.0, 1e13, unit="Pa", open_lo=True)
        nu = t.number("nu", 0.0, 0.4999, unit="")
        mat: ElasticMaterial | DCMaterial = ElasticMaterial(E, nu)
    elif model == "duncan-chang":
        given = [k for k in ("triaxial", "parameters", "table1") if t.has(k)]
        if len(given) != 1:
            raise t.fail("triaxial", "a duncan-chang material needs its data, one of: triaxial "
                         "(a CSV of drained tests, fitted on reading), parameters (a JSON file or "
                         "an inline table) or table1 (the paper's rockfill I, II or III)"
                         + (f"; got {', '.join(given)}" if given else ""))
        settings = _dc_settings(t)
        if given[0] == "triaxial":
            from dlsm.material.calibration import fit_dc
            from dlsm.material.triaxial_data import parse_column_map, read_triaxial_csv

            csv = _path(t, "triaxial", base, (".csv", ".txt"))
            cols = t.take("columns", str, "")
            unit = t.take("strain_unit", str, "fraction")
            tests = read_triaxial_csv(csv, strain_unit=unit,
                                      columns=parse_column_map(cols) if cols else None)
            params = fit_dc(tests, source=str(csv)).params
            source, data_path = f"fitted from {csv.name}", csv
        elif given[0] == "table1":
            from dlsm.material.duncan_chang import TABLE1

            name = t.take("table1", str)
            if name not in TABLE1:
                raise t.fail("table1", f"must be one of {', '.join(TABLE1)}, got {name!r}")
            params = TABLE1[name]
            source = f"the paper's Table 1, rockfill {name}"
        elif isinstance(t.data["parameters"], dict):
            from dlsm.material.duncan_chang import PARAM_KEYS, DCParams

            p = t.table("parameters")
            vals = {k: p.take(k, float) for k in PARAM_KEYS if k != "pa_kpa" or p.has(k)}
            p.done()
            try:
                params = DCParams(**vals)
            except InputError as exc:
                raise t.fail("parameters", str(exc)) from None
            source = "inline parameters"
        else:
            from dlsm.material.commands import load_params

            js = _path(t, "parameters", base, (".json",))
            params = load_params(str(js))
            source, data_path = f"parameters from {js.name}", js
        mat = DCMaterial(params, settings)
    else:
        raise t.fail("model", f"must be elastic or duncan-chang, got {model!r}")
    rho = t.number("density", *DENSITY_RANGE, unit="kg/m^3")
    un_star = t.number("un_star", 0.0, 1.0, default=None, unit="m", open_lo=True)
    t.done()
    return MaterialZone(tuple(groups), mat, rho, un_star, source, data_path)


def _components(t: _Table, k: str, v: Any) -> tuple[int, ...]:
    if not (isinstance(v, list) and v and all(c in AXES for c in v)):
        raise t.fail(k, f"must be a list of components among x, y, z, got {v!r}")
    return tuple(sorted({AXES[c] for c in v}))


def _restraint(t: _Table) -> Restraint:
    if t.has("point"):  # a point restraint: fixed components at one point
        if t.has("group") or t.has("displacement"):
            raise t.fail("point", "a point restraint takes point and fix only")
        point = _point(t, "point", t.take("point", list), (3,))
        fixed = _components(t, "fix", t.take("fix", list))
        t.done()
        return Restraint("", fixed, point=point)
    group = t.take("group", str)
    fixed = _components(t, "fix", t.take("fix", list)) if t.has("fix") else ()
    disp = {}
    if t.has("displacement"):
        d = t.table("displacement")
        for c in list(d.data):
            if c not in AXES:
                raise d.fail(c, "unknown component (x, y or z)")
            disp[AXES[c]] = d.number(c, -1e3, 1e3, unit="m")
        d.done()
    if not fixed and not disp:
        raise t.fail("fix", "a restraint needs fix = [...] or displacement = {...}")
    if set(fixed) & set(disp):
        raise t.fail("displacement", "a component is both fixed and displaced")
    t.done()
    return Restraint(group, fixed, disp)


def _load(t: _Table, vertical: int) -> Load:
    kind = t.take("kind", str)
    if kind == "gravity":
        ld = Load("gravity", value=(t.number("g", 0.0, 100.0, default=9.81, unit="m/s^2"),),
                  axis=vertical)
    elif kind == "traction":
        v = t.take("value", list)
        ld = Load("traction", t.take("group", str), _point(t, "value", v, (3,)))
    elif kind == "pressure":
        ld = Load("pressure", t.take("group", str), (t.number("value", -1e10, 1e10, unit="Pa"),))
    elif kind == "acceleration":
        axis = t.take("axis", str, "x")
        if axis not in AXES:
            raise t.fail("axis", f"must be x, y or z, got {axis!r}")
        ld = Load("acceleration", value=(t.number("coefficient", -5.0, 5.0),), axis=AXES[axis])
    else:
        raise t.fail("kind", f"must be one of {', '.join(LOAD_KINDS)}, got {kind!r}")
    t.done()
    return ld


def _stage(t: _Table, i: int) -> Stage:
    name = t.take("name", str, f"stage {i}")
    groups = t.take("groups", list, [])
    if not all(isinstance(g, str) for g in groups):
        raise t.fail("groups", "must be a list of 3-D group names")
    below = t.number("below", -1e6, 1e6, default=None, unit="m")
    if not groups and below is None:
        raise t.fail("groups", "a stage places groups = [...] and/or everything below = elevation")
    t.done()
    return Stage(name, tuple(groups), below)


def _output(t: _Table, dims: int) -> tuple[dict, dict]:
    lines = {}
    ln = t.table("lines", default={})
    for name in list(ln.data):
        v = ln.take(name, list)
        if len(v) != 2:
            raise ln.fail(name, "a line is [start, end]")
        lines[name] = (_point(ln, name, v[0], (dims,)), _point(ln, name, v[1], (dims,)))
    ln.done()
    points = {}
    pt = t.table("points", default={})
    for name in list(pt.data):
        points[name] = _point(pt, name, pt.take(name, list), (dims,))
    pt.done()
    t.done()
    return lines, points


def read_problem(path: str | Path) -> Problem:
    """The problem in a TOML file (see the module docstring)."""
    p = Path(path)
    src = str(p)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", path=src) from None
    except UnicodeDecodeError:
        raise InputError("not a UTF-8 text file", path=src) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML ({exc})", path=src) from None
    base = p.resolve().parent
    top = _Table(data, "", src)
    head = top.table("problem")
    name = head.take("name", str)
    if not name.replace("-", "").replace("_", "").isalnum():
        raise head.fail("name", f"letters, digits, - and _ only (it names the output files), got {name!r}")
    description = head.take("description", str, "")
    geometry = _geometry(top.table("geometry"), base)
    default_up = "y" if geometry.plane_axis == 2 else "z"
    up = head.take("vertical", str, default_up)
    if up not in AXES:
        raise head.fail("vertical", f"must be x, y or z, got {up!r}")
    head.done()
    vertical = AXES[up]
    sizes = _sizes(top.table("sizes"))
    materials = tuple(_material(t, base) for t in top.tables("material"))
    if not materials:
        raise top.fail("material", "at least one [[material]] is needed")
    seen: dict[str, int] = {}
    for i, m in enumerate(materials):
        for g in m.groups:
            if g in seen:
                raise top.fail(f"material[{i + 1}].groups", f"group {g!r} already has material[{seen[g] + 1}]")
            seen[g] = i
    restraints = tuple(_restraint(t) for t in top.tables("restraint"))
    if not restraints:
        raise top.fail("restraint", "at least one [[restraint]] is needed (a free body has no equilibrium)")
    loads = tuple(_load(t, vertical) for t in top.tables("load"))
    if sum(ld.kind == "gravity" for ld in loads) > 1:
        raise top.fail("load", "gravity given twice")
    stages = tuple(_stage(t, i + 1) for i, t in enumerate(top.tables("stage")))
    run = top.table("increments", default={})
    per_stage = run.take("per_stage", int, 2)
    n_load = run.take("loading", int, 1)
    if not 1 <= per_stage <= 1000:
        raise run.fail("per_stage", f"must lie in [1, 1000], got {per_stage}")
    if not 1 <= n_load <= 100000:
        raise run.fail("loading", f"must lie in [1, 100000], got {n_load}")
    run.done()
    dims = 2 if geometry.kind == "slice" else 3
    lines, points = _output(top.table("output", default={}), dims)
    top.done()
    return Problem(name, description, geometry, sizes, materials, restraints, loads, stages,
                   per_stage, n_load, lines, points, vertical, src)
