"""The DLSM lattice: particles, bonds, volumes, alpha_3D, CSR neighbour lists, particle sets."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Lattice:
    """A lattice of particles joined by bonds (i < j). SI units (m, m^2, m^3).

    Attributes
    ----------
    x0: (N, 3) float64 initial particle positions.
    volume: (N,) particle represented volume V' (Eq. 25, or the particle's own cell volume).
    radius: (N,) particle radius.
    spacing: the particle size h the lattice was built with.
    bond_i, bond_j: (B,) int64 particle indices, bond_i < bond_j.
    l0: (B,) initial bond lengths; n0: (B, 3) initial unit vectors from i to j.
    alpha3d: Eq. 13, sum(l0^2) / V over all bonds, V the total particle volume.
    nbr_ptr: (N + 1,) int64 CSR offsets; nbr_idx: (2B,) neighbour particle; nbr_bond: (2B,) bond.
    region: (N,) int32 physical tag of the 3-D region that holds each particle.
    sets: group name -> sorted int64 particle indices (regions and faces).
    set_area: face group name -> (len(set),) tributary area of each particle on that face, m^2,
        summing to the face's area; set_normal: face group name -> (len(set), 3) outward normal.
    plane_axis: as :attr:`SceneMesh.plane_axis`.
    """

    x0: np.ndarray
    volume: np.ndarray
    radius: np.ndarray
    spacing: float
    bond_i: np.ndarray
    bond_j: np.ndarray
    l0: np.ndarray
    n0: np.ndarray
    alpha3d: float
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    nbr_bond: np.ndarray
    region: np.ndarray
    sets: dict[str, np.ndarray] = field(default_factory=dict)
    set_area: dict[str, np.ndarray] = field(default_factory=dict)
    set_normal: dict[str, np.ndarray] = field(default_factory=dict)
    plane_axis: int | None = None

    @property
    def n_particles(self) -> int:
        return int(self.x0.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bond_i.shape[0])
