"""``dlsm fit`` and ``dlsm predict``: Duncan-Chang parameters from triaxial CSV files, and curves from them."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from dlsm.errors import InputError
from dlsm.material.calibration import FitResult, cap_report, fit_dc
from dlsm.material.driver import predict_curves
from dlsm.material.duncan_chang import DCParams, DCSettings
from dlsm.material.triaxial_data import add_reader_arguments, read_triaxial_csv, reader_options


def add_fit_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", metavar="DATA.csv", help="triaxial curves: test_id,sigma3_kpa,eps_axial,q_kpa,eps_vol")
    p.add_argument("-o", "--output", metavar="params.json", help="write the fitted parameters as JSON")
    p.add_argument("--plot", metavar="fit.png", help="plot data against fitted curves")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    add_reader_arguments(p)
    p.add_argument("--no-refine", action="store_true", help="keep the closed-form estimate (no least-squares refinement)")


def _table(res: FitResult, caps: list[dict]) -> str:
    p = res.params
    out = ["Duncan-Chang parameters (compression positive, kPa):",
           f"  c = {p.c_kpa:.4f} kPa   phi = {p.phi_deg:.4f} deg   K = {p.K:.4f}   n = {p.n:.4f}   Rf = {p.Rf:.4f}",
           f"  G = {p.G:.4f}   F = {p.F:.4f}   D = {p.D:.4f}   pa = {p.pa_kpa:g} kPa",
           "",
           f"  {'test':>10} {'sigma3 kPa':>11} {'points':>6} {'eps0':>9} {'q_rms/q_peak':>13} {'ev_rms':>10} {'nu0':>7}  caps"]
    for t, c in zip(res.tests, caps):
        flag = "nu_t > nu_cap" if c["nu_cap_hit"] else ""
        out.append(f"  {t.test_id:>10} {t.sigma3_kpa:>11.4g} {t.n_used:>6d} {t.eps0:>9.2e} "
                   f"{t.q_rms_rel:>13.4f} {t.ev_rms:>10.2e} {c['nu0']:>7.3f}  {flag}")
    for n in res.notes:
        out.append(f"  note: {n}")
    return "\n".join(out)


def run_fit(args: argparse.Namespace) -> int:
    tests = read_triaxial_csv(args.data, **reader_options(args),
                              warn=lambda m: print(f"dlsm fit: warning: {m}", file=sys.stderr))
    try:
        res = fit_dc(tests, refine=not args.no_refine, source=str(args.data))
    except InputError as exc:  # parameters out of range (DCParams) name no file: these data gave them
        if exc.path is not None:
            raise
        raise InputError(f"the fit gives unusable parameters: {exc}", path=str(args.data)) from None
    caps = [cap_report(res.params, t.sigma3_kpa) for t in res.tests]
    if args.output:
        try:
            Path(args.output).write_text(json.dumps(res.params.to_dict(), indent=2) + "\n")
        except OSError as exc:
            raise InputError(f"cannot write ({exc.strerror})", path=args.output) from None
    if args.plot:
        from dlsm.material.plotting import plot_fit

        plot_fit(tests, res, args.plot)
    if args.json:
        d = res.to_json()
        for t, c in zip(d["tests"], caps):
            t.update(c)
        print(json.dumps(d))
    else:
        print(_table(res, caps))
    return 0


def add_predict_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("params", metavar="PARAMS.json", help="parameters as written by dlsm fit -o")
    p.add_argument("--sigma3", type=float, required=True, metavar="KPA", help="confining pressure, kPa (> 0)")
    p.add_argument("--eps-max", type=float, default=0.15, help="largest axial strain, fraction (default 0.15)")
    p.add_argument("--model", choices=("original", "modified"), default="modified",
                   help="Poisson ratio: original Eq. 4 or modified Eq. 10 (default modified)")
    p.add_argument("--steps", type=int, default=300, help="output points (default 300)")
    p.add_argument("-o", "--output", metavar="curves.csv", help="write here instead of standard output")


def load_params(path: str) -> DCParams:
    """Read a parameters JSON file; every problem is an InputError naming the file."""
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read file ({exc.strerror})", path=path) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        line = getattr(exc, "lineno", None)
        raise InputError(f"not valid JSON ({exc.__class__.__name__})", path=path, line=line) from None
    if not isinstance(d, dict):
        raise InputError("expected a JSON object with c_kpa, phi_deg, K, n, Rf, G, F, D", path=path)
    try:
        return DCParams.from_dict(d)
    except InputError as exc:  # a value outside its physical range (DCParams says which)
        raise InputError(str(exc), path=path) from None
    except (KeyError, ValueError, TypeError, OverflowError) as exc:
        raise InputError(str(exc).strip("'\""), path=path) from None


def _check_evaluable(params: DCParams, sigma3_kpa: float, settings: DCSettings, path: str) -> None:
    """E_i and q_f at this confinement must be finite and positive: each parameter may lie in its
    range while their combination overflows (K = 1e5 with n = 300) or underflows to zero."""
    s3 = max(sigma3_kpa, settings.sigma3_floor_kpa)
    try:
        ei = params.K * params.pa_kpa * (s3 / params.pa_kpa) ** params.n
    except OverflowError:
        ei = math.inf
    phi = math.radians(params.phi_deg)
    qf = (2 * params.c_kpa * math.cos(phi) + 2 * s3 * math.sin(phi)) / (1 - math.sin(phi))
    if not (math.isfinite(ei) and ei > 0):
        raise InputError(f"E_i = K p_a (sigma3/p_a)^n is {ei:g} kPa at sigma3 = {sigma3_kpa:g} kPa: "
                         "K, n and pa_kpa give no usable modulus there", path=path)
    if not (math.isfinite(qf) and qf > 0):
        raise InputError(f"q_f = {qf:g} kPa at sigma3 = {sigma3_kpa:g} kPa: c_kpa and phi_deg give no "
                         "usable strength there", path=path)


def run_predict(args: argparse.Namespace) -> int:
    params = load_params(args.params)
    if not (math.isfinite(args.sigma3) and args.sigma3 > 0):
        raise InputError(f"--sigma3 must be a positive pressure in kPa, not {args.sigma3:g}")
    if not (math.isfinite(args.eps_max) and 0 < args.eps_max <= 1):
        raise InputError(f"--eps-max must lie in (0, 1] (a fraction), not {args.eps_max:g}")
    if args.steps < 1:
        raise InputError("--steps must be >= 1")
    settings = DCSettings(modified=args.model == "modified")
    _check_evaluable(params, args.sigma3, settings, args.params)
    try:
        c = predict_curves(params, args.sigma3, eps_max=args.eps_max, n_steps=args.steps, settings=settings)
    except (ZeroDivisionError, FloatingPointError, OverflowError):
        c = None
    if c is None or not all(np.all(np.isfinite(a)) for a in (c.q_kpa, c.eps_vol)):
        raise InputError(f"the parameters give no finite curves at sigma3 = {args.sigma3:g} kPa "
                         "(a modulus or Poisson ratio overflows)", path=args.params)
    lines = ["eps_axial,q_kpa,eps_vol"] + [f"{e:.8e},{q:.8e},{v:.8e}" for e, q, v in zip(c.eps_axial, c.q_kpa, c.eps_vol)]
    text = "\n".join(lines) + "\n"
    if np.bitwise_or.reduce(c.flags) & 4:
        print(f"dlsm predict: note: nu capped at {settings.nu_cap} along this path", file=sys.stderr)
    if args.output:
        try:
            Path(args.output).write_text(text)
        except OSError as exc:
            raise InputError(f"cannot write ({exc.strerror})", path=args.output) from None
    else:
        sys.stdout.write(text)
    return 0
