"""Regenerate the lattice tables of docs/measurements.md (accuracy and stability of the lattice).

    .venv/bin/python docs/probes/lattice_probe.py apparent [--n 11 16 21]
    .venv/bin/python docs/probes/lattice_probe.py stability [--n 6 8]
    .venv/bin/python docs/probes/lattice_probe.py contrast [--contrast 4 10 100] [--seeds 3]

apparent: E_app/E and nu_app of a uniaxial linear-elastic cube (E = 30 GPa, nu = 0.3; rollers on
x0, y0, z0, 1 MPa on x1; Eqs. 28-31), solved statically by the implicit solver, for both
alpha_3D modes ("bulk", the default, and "global", Eq. 13 as printed).
stability: eigenvalues of the linearised stiffness K = -dF/du of a free n^3 lattice with
uniform stiffness, per nu: the smallest non-rigid real part (in units of k_n; < 0: unstable for
damped and undamped runs) and the largest imaginary part (> 0: flutter pairs, an undamped run
grows slowly).
contrast: the largest nu (step 0.01) at which a free 5^3 lattice is still stable when each
particle's E is E0 * C**u, u uniform in [0, 1) (a neighbour-to-neighbour contrast up to C; the
bond takes the mean of its particles' spring constants, as Eqs. 12 and 20), per random seed.
"""

from __future__ import annotations

import argparse

import numpy as np

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.lattice import cubic_box_lattice
from dlsm.material.duncan_chang import spring_constants
from dlsm.material.models import ElasticMaterial
from dlsm.state import EngineSettings, new_state

try:  # the dense K = -dF/du by unit-displacement probes (small lattices only)
    from dlsm.operations import dense_stiffness
except ImportError:
    from dlsm.solvers.explicit import stiffness_matrix as dense_stiffness


def apparent(n: int, nu: float, alpha_mode: str) -> tuple[float, float]:
    from verification.statics import solve_linear

    E = 30.0e9
    lat = cubic_box_lattice((n, n, n), 1.0 / n)
    st = new_state(lat, ElasticMaterial(E, nu), 2450.0, EngineSettings(alpha_mode=alpha_mode))
    cond = Conditions(lat)
    for a in range(3):
        cond.roller(measure.face_pair(a)[0], a)
    cond.pressure("x1", 1.0e6)
    res = solve_linear(st, cond, "implicit", measure_sets=["x0"], tol=1e-9)
    eps = measure.face_strains(lat, st.u)
    sigma = measure.face_stress(lat, "x0", res.reaction["x0"])[0]
    return -sigma / eps[0] / E, -eps[1] / eps[0]


def spectrum(n: int, nu: float, contrast: float = 1.0, seed: int = 0) -> np.ndarray:
    """Non-rigid eigenvalues of K / mean(k_n) of a free n^3 lattice."""
    lat = cubic_box_lattice((n, n, n), 1.0)
    st = new_state(lat, ElasticMaterial(1.0, nu), 1.0, EngineSettings(form="total"))
    if contrast != 1.0:
        scale = contrast ** np.random.default_rng(seed).uniform(0.0, 1.0, st.n_particles)
        kn, ks = spring_constants(1.0, nu, st.alpha3d)
        st.kn_p[:] = kn * scale
        st.ks_p[:] = ks * scale
    lam = np.linalg.eigvals(dense_stiffness(st)) / np.mean(st.kn_p)
    return np.delete(lam, np.argsort(np.abs(lam))[:6])  # 3 translations + 3 rotations


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("apparent")
    a.add_argument("--n", type=int, nargs="+", default=[11, 16, 21])
    a.add_argument("--nu", type=float, default=0.3)
    s = sub.add_parser("stability")
    s.add_argument("--n", type=int, nargs="+", default=[6, 8])
    s.add_argument("--nu", type=float, nargs="+",
                   default=[round(x, 2) for x in np.arange(0.30, 0.461, 0.01)])
    c = sub.add_parser("contrast")
    c.add_argument("--contrast", type=float, nargs="+", default=[4.0, 10.0, 100.0])
    c.add_argument("--seeds", type=int, default=3)
    c.add_argument("--n", type=int, default=5)
    args = p.parse_args()
    if args.what == "apparent":
        print("alpha_mode  n   E_app/E  nu_app")
        for mode in ("bulk", "global"):
            for n in args.n:
                e, v = apparent(n, args.nu, mode)
                print(f"{mode:<10} {n:>3}  {e:.4f}   {v:.4f}", flush=True)
    elif args.what == "stability":
        print("n   nu    min Re(lambda)/k_n  max |Im(lambda)|/k_n")
        for n in args.n:
            for nu in args.nu:
                lam = spectrum(n, nu)
                print(f"{n:<3} {nu:.2f}  {lam.real.min():+.4f}             {np.abs(lam.imag).max():.1e}",
                      flush=True)
    else:
        print(f"contrast  largest stable nu per seed ({args.n}^3 lattice)")
        for C in args.contrast:
            out = []
            for seed in range(args.seeds):
                last = None
                for nu in np.arange(0.20, 0.451, 0.01):
                    if spectrum(args.n, nu, C, seed).real.min() > 0.0:
                        last = round(float(nu), 2)
                    else:
                        break
                out.append(last)
            print(f"{C:<9g} {out}", flush=True)


if __name__ == "__main__":
    main()
