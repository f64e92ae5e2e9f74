"""Off-screen pictures of a lattice: particles coloured by group (pyvista, no display needed).

Headless rendering: VTK >= 9.4 falls back to EGL with Mesa's software driver when there is no X
server (Debian packages libegl1, libegl-mesa0, libgl1-mesa-dri).
"""

from __future__ import annotations

import numpy as np

from dlsm.geometry.mesh import SceneMesh
from dlsm.lattice import Lattice


def particle_groups(lat: Lattice, mesh: SceneMesh | None = None) -> tuple[np.ndarray, list[str]]:
    """One label per particle for colouring: the last face group it belongs to (faces drawn over
    regions; a plane slice's out-of-plane faces left out), else its region's name. Returns (label index (N,), names)."""
    names: list[str] = []
    label = np.full(lat.n_particles, -1, dtype=np.int64)
    regions = {tag: name for name, (dim, tag) in (mesh.groups.items() if mesh else []) if dim == 3}
    for tag in np.unique(lat.region):
        names.append(regions.get(int(tag), f"region {int(tag)}"))
        label[lat.region == tag] = len(names) - 1
    for key in lat.set_area:  # the face groups
        if lat.plane_axis is not None and abs(lat.set_normal[key][:, lat.plane_axis].mean()) > 0.9:
            continue  # the out-of-plane faces of a plane slice would hide everything
        names.append(key)
        label[lat.sets[key]] = len(names) - 1
    return label, names


def plot_lattice(lat: Lattice, mesh: SceneMesh | None, path: str, bonds: bool = False,
                 window_size: tuple[int, int] = (1200, 900)) -> None:
    """Render the particles (spheres of the lattice's radius, coloured by group) to ``path``."""
    import pyvista as pv

    label, names = particle_groups(lat, mesh)
    cloud = pv.PolyData(lat.x0)
    cloud["group"] = label
    p = _plotter(window_size)
    n_shown = lat.n_particles
    if n_shown <= 200_000:
        glyphs = cloud.glyph(geom=pv.Sphere(radius=0.5 * lat.spacing, theta_resolution=8, phi_resolution=6),
                             scale=False, orient=False)
        mesh_obj = glyphs
    else:  # too many spheres: points
        mesh_obj = cloud
    import matplotlib
    from matplotlib.colors import ListedColormap

    base = matplotlib.colormaps["tab20" if len(names) > 10 else "tab10"]
    colours = [base(i % base.N)[:3] for i in range(len(names))]
    p.add_mesh(mesh_obj, scalars="group", cmap=ListedColormap(colours), n_colors=len(names),
               clim=[-0.5, len(names) - 0.5], show_scalar_bar=False, point_size=3)
    if bonds and lat.n_bonds <= 200_000:
        cells = np.column_stack([np.full(lat.n_bonds, 2), lat.bond_i, lat.bond_j]).ravel()
        p.add_mesh(pv.PolyData(lat.x0, lines=cells), color="gray", line_width=1, opacity=0.4)
    try:
        height = min(0.9, 0.035 * len(names))
        legend = p.add_legend([[nm, c] for nm, c in zip(names, colours)], bcolor="white",
                              size=(0.14, height), face="circle")
        # pyvista centres a tall legend; pin it to the upper right corner (normalised viewport)
        for coord, value in ((legend.GetPositionCoordinate(), (0.85, 0.98 - height)),
                             (legend.GetPosition2Coordinate(), (0.14, height))):
            coord.SetCoordinateSystemToNormalizedViewport()
            coord.SetValue(*value)
    except Exception:  # legends differ slightly between pyvista versions; the picture stays
        pass
    p.add_text(f"{mesh.name if mesh else 'lattice'}: {lat.n_particles} particles, h = {lat.spacing:g} m",
               font_size=10, color="black")
    _view_and_save(p, lat, path)


def _plotter(window_size: tuple[int, int]):
    """An off-screen pyvista plotter on white (VTK's X-server warning silenced: it falls back
    to EGL by itself)."""
    import pyvista as pv

    try:
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    except Exception:
        pass
    pv.OFF_SCREEN = True
    p = pv.Plotter(off_screen=True, window_size=list(window_size))
    p.set_background("white")
    return p


def _view_and_save(p, lat: Lattice, path: str, view: str = "isometric") -> None:
    if lat.plane_axis is not None:
        view = "xyz"[lat.plane_axis]
    if view == "isometric":
        p.view_isometric()
    else:  # look along that axis
        a = "xyz".index(view)
        p.view_vector(np.eye(3)[a], viewup=[0, 1, 0] if a == 2 else [0, 0, 1])
    p.reset_camera()
    p.screenshot(path)
    p.close()


def plot_cracks(lat: Lattice, bond_broken: np.ndarray, u: np.ndarray, path: str, title: str,
                magnify: float = 0.0, view: str = "z",
                window_size: tuple[int, int] = (1200, 800)) -> bool:
    """Render a fractured lattice to ``path``: particles coloured by damage (the fraction of
    their bonds that broke, 0-1), broken bonds as red lines between their particles.

    bond_broken: (n_bonds,) bool; u: (N, 3) displacements (m), drawn ``magnify`` times
    (0: undeformed positions); view: "isometric" or the axis to look along ("x", "y", "z";
    a plane slice is always seen along its plane axis).

    The picture is rendered in a fresh interpreter (``python -c``, the arrays passed in a
    temporary .npz): VTK's off-screen context was measured to abort (std::bad_alloc) in a
    process that had run dolfinx before, and a multiprocessing "spawn" child re-imports the
    caller's main script, which hangs a script without a ``__main__`` guard. Returns whether it
    was written (a failed render is a warning, never a failed run)."""
    import json
    import subprocess
    import sys
    import tempfile
    import warnings
    from pathlib import Path

    x = lat.x0 + magnify * np.asarray(u)
    meta = {"spacing": float(lat.spacing), "plane_axis": lat.plane_axis, "path": str(path),
            "title": title, "view": view, "window_size": list(window_size)}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "cracks.npz"
        np.savez(data, x=x, bond_i=lat.bond_i, bond_j=lat.bond_j,
                 bond_broken=np.asarray(bond_broken, dtype=bool), meta=json.dumps(meta))
        code = "import sys; from dlsm.geometry.plot import _render_cracks_file; _render_cracks_file(sys.argv[1])"
        proc = subprocess.run([sys.executable, "-c", code, str(data)], capture_output=True, text=True)
    if proc.returncode != 0:
        warnings.warn(f"{path}: the crack picture could not be rendered (exit {proc.returncode}: "
                      f"{proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else 'no message'})")
        return False
    return True


def _render_cracks_file(data: str) -> None:
    """The renderer's entry in its own interpreter: :func:`_render_cracks` on a .npz of
    :func:`plot_cracks`."""
    import json

    with np.load(data, allow_pickle=False) as z:
        m = json.loads(str(z["meta"]))
        _render_cracks(z["x"], z["bond_i"], z["bond_j"], z["bond_broken"], m["spacing"],
                       m["plane_axis"], m["path"], m["title"], m["view"], tuple(m["window_size"]))


def _render_cracks(x, bond_i, bond_j, bond_broken, spacing, plane_axis, path, title, view,
                   window_size) -> None:
    import pyvista as pv

    n = x.shape[0]
    lat = _View(plane_axis)
    count = np.bincount(bond_i, minlength=n) + np.bincount(bond_j, minlength=n)
    b = np.nonzero(bond_broken)[0]
    broken = np.bincount(bond_i[b], minlength=n) + np.bincount(bond_j[b], minlength=n)
    cloud = pv.PolyData(x)
    cloud["damage"] = broken / np.maximum(count, 1)
    p = _plotter(window_size)
    p.add_mesh(cloud, scalars="damage", cmap="viridis", clim=[0.0, 1.0], point_size=9,
               render_points_as_spheres=True, scalar_bar_args={"title": "damage (broken / bonds)",
                                                              "color": "black"})
    if b.size:
        cells = np.column_stack([np.full(b.size, 2), bond_i[b], bond_j[b]]).ravel()
        p.add_mesh(pv.PolyData(x, lines=cells), color="red", line_width=2)
    p.add_text(f"{title}: {b.size} broken bonds, h = {spacing:g} m", font_size=10, color="black")
    _view_and_save(p, lat, path, view)


class _View:
    """What :func:`_view_and_save` reads of a lattice (a spawned renderer gets no Lattice)."""

    def __init__(self, plane_axis):
        self.plane_axis = plane_axis
