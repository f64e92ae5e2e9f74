"""dam-settlement: staged 10-layer construction of the rockfill dam slice, Duncan-Chang rockfill III.

Set-up (paper Section 5.2 / Fig. 15; the profile is the geometry module's choice, the paper gives
none): dlsm.geometry.scenes.dam_settlement, 45 m high, 10 layers of 4.5 m (regions layer_1 ..
layer_10), crest 10 m, slopes 1V:1.5H; plane strain slice (plane_axis 2): u_z = 0 on every
particle (DLSM) / on the back and front faces of a one-element-thick slice (FEM, P1: every node
lies on one of them, so plane strain is exact there too); foundation fixed (all components).

The problem (material, density, floor, restraint, gravity, stages) is read from its one
definition, dlsm/problem/paper/dam-settlement.toml. Material: rockfill III of Table 1 (the paper fits it to Fu et al.'s triaxial data, which we do
not have: the parameters are taken as printed). Self-weight with rho = 2150 kg/m^3 (compacted
rockfill, 2100-2200). The paper's "initial pressure of 100 kPa for DC stability": both methods
use a sigma3 floor of 100 kPa in DCSettings (E_i, q_f and nu_t never see less confinement than
100 kPa). reference_fem.staged's own ``initial_pressure_kpa`` *shifts* the stress by 100 kPa
where the tangent is evaluated; the DLSM engine has no such shift, so the FEM runs with
initial_pressure_kpa = 0 and the same floor: both solve the same problem.

Stages: layer k is placed (Increment(activate=["layer_k"])) stress-free and at rest, and its own
weight is applied (one load per layer, ramped in N_SUB increments); displacements count from
placement, as a settlement gauge installed when the fill reaches it does. DLSM: ctx.solver
(explicit damped relaxation, or the implicit tangent driver). FEM: reference_fem.staged
(incremental DC, mid-increment steps with equilibrium correction).

Lattice: the node lattice with cut cubes (dlsm.lattice.build_lattice boundary "cells"): the
slopes conform (each grid cube keeps its solid fraction), a layer's nodes on its top interface are
placed with it (as the FEM's interface nodes are), and a cube counts from its placement (all its
corners placed), so a layer's temporary top is a surface.

Outputs (Fig. 15): settlement (-u_y) along vertical_1, vertical_2 and horizontal displacement u_x
along horizontal_1 after the last stage. DLSM values are per particle row of each line's set
(the mean of the particles of the row); the FEM is sampled at the rows' tributary centroids
(z = mid-slice); a row whose centroid lies outside the solid has no FEM value and is counted in
``rows_outside_solid``. A linear-elastic twin of the run (same lattice, same FEM mesh) separates the
lattice's error from the DC model's; the closed form of a laterally confined column
(reference_fem.staged.oedometer_settlement_m) is drawn on the LE plot for orientation only (the
dam is not a confined column).

Convergence study (quick, full): the DC run at every particle size with both DLSM solvers
(rows "dlsm-explicit", "dlsm-implicit"; the metrics come from ctx.solver at the finest size) and
the FEM at every mesh ("fem-P2": quadratic displacements with the stress at the quadrature
points, free of volumetric locking as nu -> 0.49; P1 at the test level, which only checks that
the scene runs), each peak settlement against the finest FEM; observed orders (``dlsm_observed_order``, ``dlsm_observed_order_by_solver``,
``fem_observed_order``), the speed-accuracy plot, and ``implicit_vs_explicit`` at the finest size.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.geometry.scenes import dam_settlement
from dlsm.layout import global_sizes
from dlsm.solvers import explicit, implicit
from dlsm.solvers.distributed import scene_part, set_rows, write_state
from dlsm.solvers.solve import solve
from dlsm.state import EngineSettings, new_state
from dlsm.material.models import DCMaterial, ElasticMaterial
from dlsm.problem import paper_problem
from dlsm.problem.lattice_run import restrain
from verification.convergence import observed_order
from verification.plots import line_plot, speed_accuracy
from verification.scene import Checkpoints, MethodStats, RunContext, SceneResult, Tolerance, no_checkpoints
from dlsm.solvers.run import Increment

NAME = "dam-settlement"
DESCRIPTION = ("staged 10-layer rockfill dam (DC rockfill III, self-weight): settlement and "
               "horizontal displacement on the monitoring lines, DLSM against the staged DC FEM")
# the material, density, sigma3 floor, restraint, gravity and stages: the dam problem's one
# definition (dlsm/problem/paper/dam-settlement.toml), which both methods read here
PROBLEM = paper_problem("dam-settlement")
_ROCKFILL = PROBLEM.materials[0]
RHO = _ROCKFILL.density_kg_m3  # kg/m^3, compacted rockfill
G = PROBLEM.gravity  # m/s^2
LAYERS = [stage.groups[0] for stage in PROBLEM.stages]  # placed one by one, bottom up
N_LAYERS = len(LAYERS)
DC_SETTINGS = _ROCKFILL.material.settings  # DLSM, FEM alike (nu* 0.42, cap 0.49)
SIGMA3_FLOOR_KPA = DC_SETTINGS.sigma3_floor_kpa  # the paper's 100 kPa initial pressure (docstring)
MATERIAL = _ROCKFILL.material.params  # rockfill III of Table 1
# LE twin: E_i of rockfill III at sigma3 = 200 kPa (K p_a (2 p_a/p_a)^n ~ 110 MPa), nu = 0.3
E_LE_PA, NU_LE = 110.0e6, 0.3
# particle sizes (m), coarse to fine (the last gives the metrics); FEM mesh sizes (m)
# (4.5 m, one particle per layer, is the cheap coarse point of the convergence study)
PARTICLES = {"test": (2.25,), "quick": (4.5, 2.25, 1.5), "full": (1.5, 1.0, 0.5)}
FEM_MESH = {"test": (3.0,), "quick": (4.5, 3.0), "full": (3.0, 2.0, 1.5)}
# FEM degree per level: P2 carries nu up to the 0.49 cap without locking (docs/fem_reference.md:
# its peak settlement at 3 m is within 1e-4 of its 1.5 m value)
FEM_DEGREE = {"test": 1, "quick": 2, "full": 2}
# both DLSM solvers run the particle sizes of the study (quick, full); at test only ctx.solver
SOLVERS = ("explicit", "implicit")
# particles across the DLSM slice (z): the lattice wraps its bonds around the slice (periodic,
# dlsm.lattice.regular_lattice), so 3 — the fewest that wrap without doubling bonds — is exact.
# (With free z faces the faces were a boundary layer: +15 % peak settlement with 3 across.)
SLICE_PARTICLES = {"test": 3, "quick": 3, "full": 3}
# increments per layer: explicit relaxation re-evaluates the tangent every step (4 sub-steps
# instead of 1 moved the peak settlement by 2 % at h = 2.25 m); the implicit driver's
# trapezoidal increments are second order: at h = 2.25 m the peak settlement with 2 / 4 / 8 per
# layer was 0.55343 / 0.55468 / 0.55495 m: 2 is 0.3 % from 8, well inside the explicit
# reference's own 2 % increment error, at a quarter of the cost; the FEM is mid-increment
# (second order)
N_SUB = {"explicit": 1, "implicit": 2}
FEM_N_SUB = 4

def tolerances(level: str) -> dict[str, Tolerance]:
    """h/H at the level's finest lattice (3.3 % at quick, 5 % at test, 1.1 % at full): on the node
    lattice with cut cubes the dam's whole cubes carry uniform strain exactly, and what is left
    is first order in h at the cut slopes and at each layer's temporary top (measured at the
    peak, explicit / implicit: 3.9 / 3.4 % at h/H = 10 %, 1.8 / 1.2 % at 5 %, 1.2 / 0.6 % at
    3.3 %)."""
    h = PARTICLES[level][-1]
    lim = round(h / 45.0, 4)
    why = (f"h/H = {h:g}/45 m: the cut slopes and the layers' temporary tops, first order in h "
           "(docs/measurements.md, the node lattice)")
    return {
        "settlement_max_rel_error": Tolerance(lim, why),
        "settlement_profile_rms_rel": Tolerance(lim, why + ", along the whole profile"),
        "horizontal_profile_rms_rel": Tolerance(lim, why + "; u_x, the small antisymmetric part "
                                                "of the field, gets the settlement's bar"),
    }


TOLERANCES = tolerances("quick")


# both solvers solve the same lattice: their peak settlements may differ by no more than the
# explicit run's own convergence tolerance, measured in the same run (metric: the excess over it)
AGREEMENT = Tolerance(0.0, "implicit and explicit solve the same lattice: their peak settlements "
                      "may differ by at most the explicit run's own convergence tolerance (its last "
                      "particle-size step plus both runs' increment error from doubling the "
                      "explicit increments, both measured in this run)")


def _log(msg: str) -> None:
    sys.stderr.write(f"[dam-settlement] {msg}\n")
    sys.stderr.flush()


def _rows(x0: np.ndarray, h: float, along: int,
          below_y: float | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
    """Rows of a line's particles (their positions ``x0`` (n, 3), in the lattice's order):
    coordinate along the line (m) and the rows of ``x0`` per row of the line. ``below_y``:
    keep only the particles with y <= below_y (a line on a layer interface: see LINES)."""
    idx = np.arange(x0.shape[0])
    if below_y is not None:
        idx = idx[x0[idx, 1] <= below_y + 1e-9 * h]
    c = x0[idx, along]
    key = np.round((c - c.min()) / h).astype(np.int64)  # rows lie h apart on either lattice
    groups = [idx[key == k] for k in np.unique(key)]
    return np.array([x0[g, along].mean() for g in groups]), groups


LINES = {"vertical_1": (1, 1), "vertical_2": (1, 1), "horizontal_1": (0, 0)}  # name: (along, component)
# horizontal_1 lies at half height, H/2 = 22.5 m: the interface of layers 5 and 6, where the
# displacement since placement has two values (layer 6 counts from its own placement). On the
# paper's lattice the line fell on a cell face (h = 1.5, 0.75, 0.5 m: 22.5/h whole) and its set
# held the rows on both sides, whose mean mixed the two (horizontal_profile_rms_rel 4.6 / 0.58 /
# 6.8 / 6.5 % at h = 1.5 / 1.0 / 0.75 / 0.5 m); the line samples the row at or below it (layer
# 5, which holds the interface, as the FEM's interface nodes are placed with layer 5). On the
# node lattice that row is the interface's own nodes.
ON_INTERFACE = ("horizontal_1",)
BOUNDARY = "cells"  # dlsm.lattice.build_lattice: the node lattice with cut cubes


def dlsm_run(h: float, elastic: bool, solver: str, n_slice: int, ck: Checkpoints = no_checkpoints,
             n_sub: int | None = None) -> dict:
    """Stage the dam on the lattice of size h (m), n_slice particles across the slice, n_sub
    load increments per layer (default N_SUB[solver]); per-row profiles of the lines (m)."""
    t0 = time.perf_counter()
    scene = dam_settlement(particle_size_m=h, mesh_size_m=max(h, 3.0), thickness_m=n_slice * h)
    # the node lattice with cut cubes: the slopes conform, a layer's nodes on its top interface
    # are placed with it (as a finite element's), and its cubes count from their placement
    lat, layout = scene_part(scene, h, BOUNDARY)  # under mpirun this rank's part alone
    mat = ElasticMaterial(E_LE_PA, NU_LE) if elastic else DCMaterial(MATERIAL, DC_SETTINGS)
    st = new_state(lat, mat, RHO, EngineSettings(), active=np.zeros(lat.n_particles, bool))
    st.layout = layout
    cond = Conditions(lat)
    restrain(cond, PROBLEM, layout)
    cond.fix_particles(np.arange(lat.n_particles), (2,))  # plane strain: u_z = 0 everywhere
    for k, layer in enumerate(LAYERS, 1):
        cond.body_acceleration((0.0, -G, 0.0), f"weight_{k}", layer)
        cond.factors[f"weight_{k}"] = 0.0
    n_sub = N_SUB[solver] if n_sub is None else n_sub
    sub_tag = "" if n_sub == N_SUB[solver] else f"_sub{n_sub}"
    incs = [Increment(factors={f"weight_{k}": j / n_sub},
                      activate=[layer] if j == 1 else [], label=f"layer {k} ({j}/{n_sub})")
            for k, layer in enumerate(LAYERS, 1) for j in range(1, n_sub + 1)]
    tag = f"{'le' if elastic else 'dc'}_h{h:g}m" + (sub_tag if solver == "explicit" else "_implicit")
    qs = explicit.QuasiStaticSettings(tol=1e-5, max_steps=50_000, ramp_steps=explicit.ramp_for(lat, axis=1,
                                                                                             layout=layout))
    hist = solve(st, cond, incs, solver, explicit_settings=qs,
                 implicit_settings=implicit.ImplicitSettings(tol=1e-5), **ck(tag))
    prof = {}
    cen = measure.tributary_centroid(lat)  # where each particle's displacement is read
    for name, (along, comp) in LINES.items():
        y_line = float(scene.lines[name][0, 1]) if name in ON_INTERFACE else None
        rows = set_rows(st, lat.sets[name], np.hstack([lat.x0, cen, st.u]))  # over the ranks
        s, groups = _rows(rows[:, :3], lat.spacing, along, y_line)
        prof[name] = {"s": s, "xy": np.array([rows[g, 3:5].mean(axis=0) for g in groups]),
                      "u": np.array([rows[g, 6 + comp].mean() for g in groups])}
    particles, bonds = global_sizes(st)
    return {"size_m": h, "profiles": prof, "particles": particles, "bonds": bonds,
            "steps": int(sum(hist.steps)), "converged": all(hist.converged),
            "wall_s": time.perf_counter() - t0, "state": st, "scene": scene}


def fem_run(mesh_m: float, elastic: bool, degree: int = 1) -> dict:
    """The staged FEM on a one-element-thick slice (P1 or P2, linear elastic or DC)."""
    from reference_fem.elastic import Fixed
    from reference_fem.problem import fixed_conditions
    from reference_fem.staged import solve_staged

    t0 = time.perf_counter()
    scene = dam_settlement(mesh_size_m=mesh_m, thickness_m=mesh_m)
    mat = ElasticMaterial(E_LE_PA, NU_LE) if elastic else DCMaterial(MATERIAL, DC_SETTINGS)
    fixed = fixed_conditions(PROBLEM) + [Fixed("back", (2,)), Fixed("front", (2,))]
    res = solve_staged(scene, [[layer] for layer in LAYERS], mat, RHO, fixed,
                       degree=degree, n_sub=1 if elastic else FEM_N_SUB, initial_pressure_kpa=0.0, g_m_s2=G,
                       n_line=4 * N_LAYERS + 1)
    return {"size_m": mesh_m, "res": res, "z_mid": 0.5 * scene.meta["thickness_m"],
            "wall_s": time.perf_counter() - t0, "dofs": res.dofs, "degree": degree}


# the report's convergence table: the size study's errors (convergence-row key -> what it is)
CONVERGENCE_ERRORS = {"error": "peak settlement against the staged FEM"}
CONVERGENCE_NOTE = "the rows' sizes are the particle sizes of the staged runs (one per layer at 4.5 m)"


def _row(method: str, size_m: float, wall_s: float, error: float, particles=None, bonds=None,
         dofs=None, steps=None) -> dict:
    """One convergence row, the same keys for every method (the report's table takes the
    first row's keys)."""
    return {"method": method, "size_m": size_m, "particles": particles, "bonds": bonds, "dofs": dofs,
            "steps": steps, "wall_s": wall_s, "error": error}


def _fem_peak_m(fem: dict) -> float:
    """Peak settlement (m, positive down) on vertical_1 of a FEM run's line record."""
    return float(-np.nanmin(fem["res"].lines["vertical_1"]["u_m"][-1][:, 1]))


def agreement(a: dict, b: dict) -> dict:
    """How far two DLSM runs on the same lattice lie apart: relative difference of their peak
    settlements and the RMS of the settlement / u_x profile differences (over the rows of the
    vertical / horizontal lines) relative to b's peak values."""
    vert = ("vertical_1", "vertical_2")
    wa = np.concatenate([-a["profiles"][n]["u"] for n in vert])
    wb = np.concatenate([-b["profiles"][n]["u"] for n in vert])
    xa, xb = a["profiles"]["horizontal_1"]["u"], b["profiles"]["horizontal_1"]["u"]
    return {"settlement_max_rel_diff": float(abs(wa.max() - wb.max()) / wb.max()),
            "settlement_profile_rms_rel_diff": float(np.sqrt(np.mean((wa - wb) ** 2)) / wb.max()),
            "horizontal_profile_rms_rel_diff": float(np.sqrt(np.mean((xa - xb) ** 2)) / np.max(np.abs(xb)))}


def fem_at(fem: dict, xy: np.ndarray, comp: int) -> np.ndarray:
    """FEM displacement component (m) at the points (x, y, mid-slice)."""
    from reference_fem.sampling import eval_function

    pts = np.column_stack([xy, np.full(xy.shape[0], fem["z_mid"])])
    return eval_function(fem["res"].fm, fem["res"].u, pts)[:, comp]


def compare(dl: dict, fem: dict) -> dict:
    """The contract's metrics of one DLSM run against one FEM run, sampled at the DLSM rows
    (their tributary centroids). A row whose centroid lies outside the solid (a cut cube's
    corner beyond a slope, at the end of a line) has no FEM value: it is left out of the
    comparison and counted (``rows_outside_solid``)."""
    f = {n: fem_at(fem, dl["profiles"][n]["xy"], c) for n, (_, c) in LINES.items()}
    ok = {n: np.isfinite(v) for n, v in f.items()}
    vert = ("vertical_1", "vertical_2")
    w_dl = np.concatenate([-dl["profiles"][n]["u"][ok[n]] for n in vert])
    w_fe = np.concatenate([-f[n][ok[n]] for n in vert])
    wmax = np.max(w_fe)
    h_ok = ok["horizontal_1"]
    ux_dl, ux_fe = dl["profiles"]["horizontal_1"]["u"][h_ok], f["horizontal_1"][h_ok]
    return {
        "fem_profiles": f,
        "rows_outside_solid": int(sum(np.count_nonzero(~v) for v in ok.values())),
        "settlement_max_rel_error": float(abs(np.max(w_dl) - wmax) / wmax),
        "settlement_profile_rms_rel": float(np.sqrt(np.mean((w_dl - w_fe) ** 2)) / wmax),
        "horizontal_profile_rms_rel": float(np.sqrt(np.mean((ux_dl - ux_fe) ** 2)) / np.max(np.abs(ux_fe))),
        "dlsm_settlement_max_m": float(np.max(w_dl)), "fem_settlement_max_m": float(wmax),
        "dlsm_ux_max_abs_m": float(np.max(np.abs(ux_dl))), "fem_ux_max_abs_m": float(np.max(np.abs(ux_fe))),
    }


def _plots(ctx: RunContext, tag: str, dls: list[dict], fem: dict, cmp_last: dict, elastic: bool) -> list[str]:
    files = []
    kind = "linear elastic" if elastic else "DC rockfill III"
    for name in ("vertical_1", "vertical_2"):
        series = [{"x": -d["profiles"][name]["u"] * 1e3, "y": d["profiles"][name]["s"], "fmt": "o-",
                   "label": f"DLSM h = {d['size_m']:g} m"} for d in dls]
        rec = fem["res"].lines[name]
        series.append({"x": -rec["u_m"][-1][:, 1] * 1e3, "y": rec["points"][:, 1], "fmt": "k-",
                       "label": f"FEM P{fem['degree']}, mesh {fem['size_m']:g} m"})
        if elastic:
            from reference_fem.staged import oedometer_settlement_m

            H = dls[-1]["scene"].meta["height_m"]
            z = np.linspace(0.0, H, 181)
            M = E_LE_PA * (1 - NU_LE) / ((1 + NU_LE) * (1 - 2 * NU_LE))
            series.append({"x": oedometer_settlement_m(z, H, N_LAYERS, RHO * G, M) * 1e3, "y": z,
                           "fmt": "g:", "label": "confined column (closed form, orientation)"})
        fn = f"dam_{tag}_settlement_{name}.png"
        line_plot(ctx.out_dir / fn, series, "settlement since placement (mm)", "y (m)",
                  f"dam, {kind}: settlement along {name} after stage 10 (paper Fig. 15)")
        files.append(fn)
    series = [{"x": d["profiles"]["horizontal_1"]["s"], "y": d["profiles"]["horizontal_1"]["u"] * 1e3,
               "fmt": "o-", "label": f"DLSM h = {d['size_m']:g} m"} for d in dls]
    rec = fem["res"].lines["horizontal_1"]
    series.append({"x": rec["points"][:, 0], "y": rec["u_m"][-1][:, 0] * 1e3, "fmt": "k-",
                   "label": f"FEM P{fem['degree']}, mesh {fem['size_m']:g} m"})
    fn = f"dam_{tag}_horizontal_1.png"
    line_plot(ctx.out_dir / fn, series, "x (m), y = 22.5 m", "u_x since placement (mm)",
              f"dam, {kind}: horizontal displacement along horizontal_1 after stage 10")
    files.append(fn)
    fn = f"dam_{tag}_profiles.csv"
    with open(ctx.out_dir / fn, "w") as fh:
        fh.write("line,size_m,x_m,y_m,dlsm_u_m,fem_u_m,component\n")
        for name, (_, comp) in LINES.items():
            p = dls[-1]["profiles"][name]
            for (x, y), a, b in zip(p["xy"], p["u"], cmp_last["fem_profiles"][name]):
                fh.write(f"{name},{dls[-1]['size_m']:.6g},{x:.6g},{y:.6g},{a:.8g},{b:.8g},{'xyz'[comp]}\n")
    files.append(fn)
    return files


def run(ctx: RunContext) -> SceneResult:
    solver = ctx.solver
    conv: list[dict] = []
    metrics: dict = {}
    files: list[str] = []
    # --- linear-elastic twin: isolates the lattice's error from the DC model's
    _log("linear elastic: DLSM and FEM")
    le_dl = dlsm_run(PARTICLES[ctx.level][-1], True, solver, SLICE_PARTICLES[ctx.level], ctx.checkpoint)
    degree = FEM_DEGREE[ctx.level]
    le_fem = fem_run(FEM_MESH[ctx.level][-1], True, degree)
    le_cmp = compare(le_dl, le_fem)
    metrics.update({f"le_{k}": v for k, v in le_cmp.items() if k != "fem_profiles"})
    files += _plots(ctx, "le", [le_dl], le_fem, le_cmp, True)
    # --- Duncan-Chang, the scene proper
    fems = []
    for hm in FEM_MESH[ctx.level]:
        _log(f"DC FEM, mesh {hm:g} m")
        fems.append(fem_run(hm, False, degree))
    ref = fems[-1]
    dls = []
    by_solver: dict[str, list[dict]] = {}
    solvers = (solver,) + tuple(x for x in SOLVERS if x != solver and ctx.level != "test")
    for sv in solvers:
        runs = []
        for h in PARTICLES[ctx.level]:
            _log(f"DC DLSM ({sv}), h = {h:g} m")
            d = dlsm_run(h, False, sv, SLICE_PARTICLES[ctx.level], ctx.checkpoint)
            d["cmp"] = compare(d, ref)
            runs.append(d)
            conv.append(_row(f"dlsm-{sv}", h, d["wall_s"], d["cmp"]["settlement_max_rel_error"],
                             particles=d["particles"], bonds=d["bonds"], steps=d["steps"]))
            _log(f"  settlement_max_rel_error {d['cmp']['settlement_max_rel_error']:.3f}, "
                 f"{d['steps']} steps, {d['wall_s']:.1f} s")
        by_solver[sv] = runs
    dls = by_solver[solver]
    # FEM rows: peak settlement on vertical_1 against the finest mesh (the DLSM's reference)
    w_ref = _fem_peak_m(ref)
    for f in fems:
        conv.append(_row(f"fem-P{degree}", f["size_m"], f["wall_s"], abs(_fem_peak_m(f) - w_ref) / w_ref,
                         dofs=f["dofs"], steps=N_LAYERS * FEM_N_SUB))
    orders = {sv: observed_order([d["size_m"] for d in runs],
                                 [d["cmp"]["settlement_max_rel_error"] for d in runs])
              for sv, runs in by_solver.items()}
    metrics["dlsm_observed_order"] = orders[solver]
    metrics["dlsm_observed_order_by_solver"] = orders
    metrics["fem_observed_order"] = observed_order([f["size_m"] for f in fems[:-1]],
                                                   [abs(_fem_peak_m(f) - w_ref) / w_ref for f in fems[:-1]])
    if len(by_solver) == 2:
        e, i = by_solver["explicit"][-1], by_solver["implicit"][-1]
        me, mi = e["cmp"]["settlement_max_rel_error"], i["cmp"]["settlement_max_rel_error"]
        ex = by_solver["explicit"]
        # the explicit run's own convergence tolerance: how much its metric still moves in the
        # last particle-size step of the study, plus the increment error of both runs: the
        # explicit one from doubling its increments per layer (measured at the study's middle
        # size; Richardson for the trapezoidal scheme, second order: e = 4/3 |u_n - u_2n|),
        # the implicit one, with N_SUB's increments, (N_SUB explicit / implicit)^2 of it
        size_step = (abs(ex[-1]["cmp"]["settlement_max_rel_error"] - ex[-2]["cmp"]["settlement_max_rel_error"])
                     if len(ex) >= 2 else float("nan"))
        mid = ex[len(ex) // 2]
        _log(f"DC DLSM (explicit), h = {mid['size_m']:g} m, {2 * N_SUB['explicit']} increments per layer")
        fine = dlsm_run(mid["size_m"], False, "explicit", SLICE_PARTICLES[ctx.level], ctx.checkpoint,
                        n_sub=2 * N_SUB["explicit"])
        inc_step = agreement(fine, mid)["settlement_max_rel_diff"]
        inc_err = 4.0 / 3.0 * inc_step * (1.0 + (N_SUB["explicit"] / N_SUB["implicit"]) ** 2)
        own = size_step + inc_err
        diff = agreement(i, e)
        metrics["implicit_vs_explicit"] = {
            "size_m": e["size_m"], "settlement_max_rel_error_explicit": me,
            "settlement_max_rel_error_implicit": mi, "metric_rel_diff": abs(mi - me) / me, **diff,
            "explicit_size_step_settlement_max_rel_error": size_step,
            "explicit_increment_step_settlement_max_rel_diff": inc_step,
            "increment_error_both_runs": inc_err,
            "explicit_tolerance": own,
            "within_explicit_tolerance": bool(diff["settlement_max_rel_diff"] <= own),
            "wall_s_explicit": e["wall_s"], "wall_s_implicit": i["wall_s"]}
        metrics["implicit_vs_explicit_settlement_max_rel_diff"] = diff["settlement_max_rel_diff"]
        metrics["implicit_vs_explicit_beyond_tolerance"] = max(0.0, diff["settlement_max_rel_diff"] - own)
        _log(f"implicit vs explicit (h = {e['size_m']:g} m): settlement_max_rel_error {mi:.4f} vs {me:.4f}, "
             f"peaks {diff['settlement_max_rel_diff']:.4f} apart; explicit's own tolerance {own:.4f} "
             f"(size step {size_step:.4f} + both runs' increment error {inc_err:.4f})")
    tols = tolerances(ctx.level)
    if len(by_solver) == 2:
        tols["implicit_vs_explicit_beyond_tolerance"] = AGREEMENT
    last = dls[-1]
    metrics.update({k: v for k, v in last["cmp"].items() if k != "fem_profiles"})
    metrics["settlement_max_rel_error_by_size"] = {f"{d['size_m']:g}": d["cmp"]["settlement_max_rel_error"]
                                                   for d in dls}
    metrics["dlsm_converged"] = bool(all(d["converged"] for d in dls))
    files += _plots(ctx, "dc", dls, ref, last["cmp"], False)
    rows = [c for c in conv if c["error"] > 0]
    if rows:
        import warnings

        with warnings.catch_warnings():  # at test: one size per method, no order to fit
            warnings.simplefilter("ignore")
            speed_accuracy(ctx.out_dir / "dam_speed_accuracy.png", rows,
                           f"dam settlement: peak settlement error against the finest P{degree} "
                           "FEM (DLSM: both solvers)")
        files.append("dam_speed_accuracy.png")
    files.append(write_state(ctx.out_dir / "dam_dlsm.vtu", last["state"]).name)
    return SceneResult(
        scene=NAME, level=ctx.level, metrics=metrics,
        methods={"dlsm": MethodStats(wall_s=last["wall_s"], particles=last["particles"],
                                     bonds=last["bonds"], steps=last["steps"]),
                 "fem": MethodStats(wall_s=ref["wall_s"], dofs=ref["dofs"])},
        tolerances=tols, files=files, convergence=conv,
        notes=[f"solver {solver}, {N_SUB[solver]} increment(s) per layer; FEM P{degree} DC, mesh "
               f"{ref['size_m']:g} m, {FEM_N_SUB} mid-increment steps per layer",
               "rockfill III parameters as printed in Table 1 (fitted by the paper to Fu et al.'s "
               "data, which we do not have)",
               f"initial pressure: sigma3 floor {SIGMA3_FLOOR_KPA:g} kPa in both methods; rho {RHO:g} kg/m3"],
    )
