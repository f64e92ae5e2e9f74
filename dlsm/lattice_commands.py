"""``dlsm lattice SCENE --size H [--boundary paper|cells] [--plot out.png] [--json] [--export mesh.vtu]``.

Builds the scene's gmsh model, clips the lattice by it (the paper's, or the node lattice with
cut cubes), prints the lattice quality
report (or JSON), and optionally renders the particles coloured by group (pyvista off screen)
and writes the scene mesh for inspection (.msh / .xdmf / .vtu via meshio).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from dlsm.errors import InputError


def add_lattice_arguments(parser: argparse.ArgumentParser) -> None:
    from dlsm.geometry.scenes import ALIASES, SCENES

    parser.add_argument("scene", help="scene name: " + ", ".join(list(SCENES) + list(ALIASES)))
    parser.add_argument("--size", type=float, required=True, metavar="H",
                        help="particle size h in metres (e.g. 0.001 for the 20 mm cube)")
    parser.add_argument("--boundary", choices=("paper", "cells"), default="paper",
                        help="paper: particles at cell centres; cells: the node lattice with cut "
                             "cubes (docs/model.md, the node lattice)")
    parser.add_argument("--plot", metavar="PNG", help="render the particles coloured by group to this PNG")
    parser.add_argument("--bonds", action="store_true", help="draw the bonds in --plot (small lattices)")
    parser.add_argument("--json", action="store_true", help="print the quality report as JSON")
    parser.add_argument("--export", metavar="FILE", help="write the scene's tet mesh (.msh, .xdmf, .vtu)")
    parser.add_argument("--mesh-size", type=float, metavar="M", default=None,
                        help="tetrahedron size for the scene's gmsh mesh, m (default: the scene's)")


def run_lattice(args: argparse.Namespace) -> int:
    from dlsm.geometry.scenes import build_scene, scene_geometry
    from dlsm.lattice import build_lattice, lattice_quality

    try:
        scene_geometry(args.scene)
    except InputError as exc:
        raise InputError(f"option SCENE: {exc}") from None
    if not (np.isfinite(args.size) and args.size > 0):
        raise InputError(f"option --size: particle size must be a positive length in metres, got {args.size}")
    t0 = time.perf_counter()
    mesh = build_scene(args.scene, mesh_size_m=args.mesh_size, particle_size_m=args.size)
    t1 = time.perf_counter()
    lat = build_lattice(mesh, args.size, boundary=args.boundary)
    t2 = time.perf_counter()
    q = lattice_quality(lat, mesh.meta.get("solid_volume_m3"))
    if args.export:
        from dlsm.geometry.export import write_mesh

        write_mesh(mesh, args.export)
    if args.plot:
        from dlsm.geometry.plot import plot_lattice

        plot_lattice(lat, mesh, args.plot, bonds=args.bonds)
    if args.json:
        d = q.to_dict()
        d.update(scene=args.scene, mesh_seconds=t1 - t0, lattice_seconds=t2 - t1,
                 n_nodes=int(mesh.points.shape[0]), n_tetra=int(mesh.tetra.shape[0]),
                 plane_axis=mesh.plane_axis, meta=mesh.meta)
        print(json.dumps(d, indent=1, default=float))
    else:
        print(f"scene {args.scene}: gmsh mesh {mesh.points.shape[0]} nodes, {mesh.tetra.shape[0]} tetrahedra "
              f"({t1 - t0:.2f} s); lattice built in {t2 - t1:.2f} s")
        for line in q.lines():
            print("  " + line)
        if args.plot:
            print(f"  picture: {args.plot}")
        if args.export:
            print(f"  mesh: {args.export}")
    return 0
