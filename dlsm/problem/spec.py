"""A problem as data: geometry, materials, restraints, loads, stages and what to write.

The neutral description both methods read (``dlsm.problem.lattice_run`` for the DLSM,
``reference_fem.problem`` for the FEM): dataclasses only, no dolfinx, no engine. SI units
(m, Pa, kg/m^3, m/s^2); axes x, y, z; ``vertical`` is the up axis (gravity acts along -vertical).
A problem file (TOML, ``dlsm.problem.read``) fills these; docs/problem_files.md lists its keys.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from dlsm.material.models import DCMaterial, ElasticMaterial, Material, Zoned

AXES = {"x": 0, "y": 1, "z": 2}
G_STANDARD = 9.81  # m/s^2
LEVELS = ("test", "quick", "full")


@dataclass(frozen=True)
class Region:
    """A named 2-D polygon of a plane-strain slice (x, y in m, closed implicitly)."""

    name: str
    outline: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class FaceBox:
    """A face group of a slice or box: every boundary surface inside the box (lo, hi), m."""

    name: str
    lo: tuple[float, ...]
    hi: tuple[float, ...]


@dataclass(frozen=True)
class Geometry:
    """kind "slice": polygons extruded in z (plane strain, plane_axis 2); faces "back" (z = 0),
    "front" (z = t) and the FaceBox groups. kind "box": [0, size]^3, region "solid", faces
    x0 .. z1. kind "scene": a built-in scene (dlsm.geometry.scenes builder ``scene`` with
    ``params``). kind "file": a gmsh .geo or .msh with physical groups (``path``)."""

    kind: str
    regions: tuple[Region, ...] = ()
    faces: tuple[FaceBox, ...] = ()
    size: tuple[float, float, float] = (1.0, 1.0, 1.0)
    scene: str = ""
    params: dict = field(default_factory=dict)
    path: Path | None = None
    plane_axis: int | None = None


@dataclass(frozen=True)
class MaterialZone:
    """The material of some 3-D groups: elastic or Duncan-Chang (from a triaxial CSV fitted on
    reading, or a parameters JSON), its density and, for fracture, u_n* (m)."""

    groups: tuple[str, ...]
    material: ElasticMaterial | DCMaterial
    density_kg_m3: float
    un_star_m: float | None = None
    source: str = ""
    data_path: Path | None = None  # the triaxial CSV or parameters JSON it was read from


@dataclass(frozen=True)
class Restraint:
    """Displacement components of a face group: held at zero (``fixed``) or moved to
    ``displacement_m`` (component -> m) over the loading increments. A point restraint
    (``point`` (x, y, z) m, ``group`` empty) holds ``fixed`` at the particle nearest the point
    and at the FEM mesh vertex on it."""

    group: str
    fixed: tuple[int, ...] = ()
    displacement_m: dict[int, float] = field(default_factory=dict)
    point: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Load:
    """kind "gravity" (g, m/s^2, along -vertical; acts on placed material from its placement),
    "traction" (vector, Pa, on a face group), "pressure" (Pa, > 0 pushes into the body),
    "acceleration" (pseudo-static coefficient lambda: lambda g along ``axis``, on all material).
    Every load but gravity is ramped over the loading increments."""

    kind: str
    group: str = ""
    value: tuple[float, ...] = ()
    axis: int = 0


@dataclass(frozen=True)
class Stage:
    """One construction stage: places the listed 3-D groups, and everything not yet placed
    at or below the elevation ``below_m`` (on the vertical axis), stress-free and at rest."""

    name: str
    groups: tuple[str, ...] = ()
    below_m: float | None = None


@dataclass(frozen=True)
class LevelSizes:
    """Particle size (DLSM) and element size (FEM) per level, m; the FEM's polynomial degree
    per level."""

    particle_m: dict[str, float]
    mesh_m: dict[str, float]
    fem_degree: dict[str, int] = field(default_factory=lambda: dict.fromkeys(LEVELS, 2))


@dataclass(frozen=True)
class Problem:
    """The whole problem (see the module docstring); ``source`` is the file it came from."""

    name: str
    description: str
    geometry: Geometry
    sizes: LevelSizes
    materials: tuple[MaterialZone, ...]
    restraints: tuple[Restraint, ...]
    loads: tuple[Load, ...]
    stages: tuple[Stage, ...] = ()
    increments_per_stage: int = 2
    load_increments: int = 1
    lines: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = field(default_factory=dict)
    points: dict[str, tuple[float, ...]] = field(default_factory=dict)
    vertical: int = 1
    source: str = ""

    @property
    def fracture(self) -> bool:
        """Whether any material can break (u_n* given)."""
        return any(m.un_star_m is not None for m in self.materials)

    @property
    def gravity(self) -> float:
        """g (m/s^2) of the gravity load, 0 without one."""
        return next((float(ld.value[0]) for ld in self.loads if ld.kind == "gravity"), 0.0)

    @property
    def g_pseudo_static(self) -> float:
        """g (m/s^2) that a pseudo-static coefficient multiplies: the gravity load's, else 9.81."""
        return self.gravity or G_STANDARD

    @property
    def has_loading(self) -> bool:
        """Whether a loading phase follows the stages (a load other than gravity, or a prescribed
        displacement)."""
        return (any(ld.kind != "gravity" for ld in self.loads)
                or any(r.displacement_m for r in self.restraints))

    def material(self) -> Material:
        """The one material (one [[material]], whatever its groups), or :class:`Zoned` over every
        group the problem names (both methods take this)."""
        if len(self.materials) == 1:
            return self.materials[0].material
        groups = [g for m in self.materials for g in m.groups]
        mats = [m.material for m in self.materials for _ in m.groups]
        return Zoned(tuple(groups), tuple(mats))

    def density(self) -> dict[str, float]:
        """3-D group -> density, kg/m^3."""
        return {g: m.density_kg_m3 for m in self.materials for g in m.groups}

    def material_of(self, group: str) -> MaterialZone:
        for m in self.materials:
            if group in m.groups:
                return m
        raise KeyError(group)
