"""Particle templates: single spheres and rigid multi-sphere clumps.

Mass properties of a clump are exact when its spheres do not overlap (sum of
spheres plus the parallel-axis theorem).  Overlapping spheres are integrated
on a regular grid of cell midpoints (``resolution`` cells along the longest
extent; 96 by default gives volume and inertia within 0.5 % on the test
shapes, see tests/test_particles.py) so overlapping volume is counted once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MassProperties:
    volume: float                 # [m3]
    centre: np.ndarray            # (3,) centre of volume in the template frame
    inertia_per_density: np.ndarray   # (3, 3) inertia tensor about the centre / density


@dataclass(frozen=True)
class ClumpTemplate:
    """Rigid clump of spheres: ``offsets`` (k, 3) and ``radii`` (k,) in metres."""

    name: str
    offsets: np.ndarray
    radii: np.ndarray

    def __post_init__(self):
        off = np.asarray(self.offsets, float).reshape(-1, 3)
        rad = np.asarray(self.radii, float).reshape(-1)
        if off.shape[0] != rad.size or rad.size == 0 or np.any(rad <= 0):
            raise ValueError(f"clump {self.name}: need k >= 1 offsets and k positive radii")
        object.__setattr__(self, "offsets", off)
        object.__setattr__(self, "radii", rad)

    def overlapping(self) -> bool:
        d = np.linalg.norm(self.offsets[:, None] - self.offsets[None], axis=-1)
        s = self.radii[:, None] + self.radii[None]
        np.fill_diagonal(d, np.inf)
        return bool(np.any(d < s))

    def scaled(self, factor: float) -> "ClumpTemplate":
        return ClumpTemplate(self.name, self.offsets * factor, self.radii * factor)

    def mass_properties(self, resolution: int = 96) -> MassProperties:
        """Volume, centre and inertia/density (cached per template and resolution)."""
        cache = self.__dict__.setdefault("_mass_cache", {})
        if resolution not in cache:
            cache[resolution] = self._mass_properties(resolution)
        return cache[resolution]

    def _mass_properties(self, resolution: int) -> MassProperties:
        if not self.overlapping():
            vol = 4.0 / 3.0 * math.pi * self.radii ** 3
            com = (vol[:, None] * self.offsets).sum(0) / vol.sum()
            inertia = np.zeros((3, 3))
            for v, r, p in zip(vol, self.radii, self.offsets - com):
                inertia += v * (0.4 * r * r * np.eye(3) + (p @ p) * np.eye(3) - np.outer(p, p))
            return MassProperties(float(vol.sum()), com, inertia)
        return _grid_mass_properties(self.offsets, self.radii, resolution)


def _grid_mass_properties(offsets, radii, resolution):
    lo = (offsets - radii[:, None]).min(0)
    hi = (offsets + radii[:, None]).max(0)
    h = (hi - lo).max() / resolution
    axes = [lo[c] + h * (np.arange(int(math.ceil((hi[c] - lo[c]) / h))) + 0.5) for c in range(3)]
    X, Y, Z = np.meshgrid(*axes, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    inside = np.zeros(len(pts), dtype=bool)
    for p, r in zip(offsets, radii):
        inside |= ((pts - p) ** 2).sum(1) <= r * r
    q = pts[inside]
    dv = h ** 3
    vol = dv * len(q)
    com = q.mean(0)
    d = q - com
    inertia = dv * ((d * d).sum() * np.eye(3) - d.T @ d)
    return MassProperties(vol, com, inertia)


def perlite_flake(sphere_diameter: float = 1e-3) -> ClumpTemplate:
    """The perlite flake: 8 spheres of one diameter in one plane.

    Layout (the paper gives none): two staggered rows of four, centre spacing
    0.7 d along a row and 0.6 d between rows, all in the z = 0 plane — a flat
    flake about 2.6 d x 1.6 d x 1 d."""
    d = sphere_diameter
    pts = []
    for row in range(2):
        for k in range(4):
            pts.append(((k - 1.5) * 0.7 * d + (0.35 * d if row else 0.0) - 0.175 * d, (row - 0.5) * 0.6 * d, 0.0))
    return ClumpTemplate("perlite_flake", np.array(pts), np.full(8, 0.5 * d))
