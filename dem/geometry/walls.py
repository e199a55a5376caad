"""Analytic walls and triangle meshes.

Every wall is a rigid surface with a material and a prescribed translation
(:class:`~dem.geometry.motion.VelocityProfile`).  Kinds the kernel knows:

* ``PLANE`` — infinite plane through ``point`` with unit ``normal`` pointing to
  the side where particles live;
* ``REVOLUTION`` — a straight segment (r0, z0)–(r1, z1) in the (radius, height)
  half-plane revolved about the vertical axis through (cx, cy): a cylinder
  (r0 = r1), a cone frustum such as a funnel, or an annular disc (z0 = z1);
  contact from either side;
* ``MESH`` — triangles (e.g. read from STL); each particle touches a mesh at
  most once, at its closest triangle (right for convex heads and smooth
  surfaces; a sphere in a concave corner of one mesh feels only the nearer
  face).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .motion import VelocityProfile

PLANE, REVOLUTION, MESH = 0, 1, 2


@dataclass
class Wall:
    material: str = "steel"
    motion: VelocityProfile = field(default_factory=VelocityProfile.still)
    name: str = ""

    kind = -1

    def geometry(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reference_point(self) -> np.ndarray:
        """Point about which the wall's torque is reported (moves with the wall)."""
        return self.geometry()[:3].copy()


@dataclass
class Plane(Wall):
    point: tuple = (0.0, 0.0, 0.0)
    normal: tuple = (0.0, 0.0, 1.0)
    kind = PLANE

    def geometry(self):
        n = np.asarray(self.normal, dtype=float)
        norm = np.linalg.norm(n)
        if not norm > 0:
            raise ValueError(f"wall {self.name or 'plane'}: normal must be non-zero")
        return np.r_[np.asarray(self.point, dtype=float), n / norm]


@dataclass
class RevolutionSegment(Wall):
    centre_xy: tuple = (0.0, 0.0)
    r0: float = 0.0
    z0: float = 0.0
    r1: float = 0.0
    z1: float = 0.0
    kind = REVOLUTION

    def geometry(self):
        if min(self.r0, self.r1) < 0:
            raise ValueError(f"wall {self.name or 'revolution'}: radii must be >= 0")
        if self.r0 == self.r1 and self.z0 == self.z1:
            raise ValueError(f"wall {self.name or 'revolution'}: segment has zero length")
        return np.array([self.centre_xy[0], self.centre_xy[1], self.r0, self.z0, self.r1, self.z1])

    def reference_point(self):
        return np.array([self.centre_xy[0], self.centre_xy[1], self.z0])


def Cylinder(radius, z_bottom, z_top, centre_xy=(0.0, 0.0), **kw) -> RevolutionSegment:
    """Vertical cylinder wall of the given radius between two heights."""
    return RevolutionSegment(centre_xy=centre_xy, r0=radius, z0=z_bottom, r1=radius, z1=z_top, **kw)


def ConeFrustum(r_bottom, z_bottom, r_top, z_top, centre_xy=(0.0, 0.0), **kw) -> RevolutionSegment:
    """Conical wall (a funnel when r_top > r_bottom)."""
    if z_top <= z_bottom:
        raise ValueError("cone frustum: z_top must be above z_bottom")
    return RevolutionSegment(centre_xy=centre_xy, r0=r_bottom, z0=z_bottom, r1=r_top, z1=z_top, **kw)


def Box(lo, hi, open_top: bool = True, **kw) -> list[Plane]:
    """Planes bounding the box [lo, hi] from the inside (the top left out if open)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if np.any(hi <= lo):
        raise ValueError("box: every component of hi must exceed lo")
    prefix = kw.pop("name", "box")
    walls = []
    for axis in range(3):
        for side, point in ((+1, lo), (-1, hi)):
            if axis == 2 and side == -1 and open_top:
                continue
            n = np.zeros(3)
            n[axis] = side
            name = f"{prefix}_{'xyz'[axis]}{'lo' if side > 0 else 'hi'}"
            walls.append(Plane(point=tuple(point), normal=tuple(n), name=name, **kw))
    return walls


@dataclass
class TriangleMesh(Wall):
    triangles: np.ndarray = None          # (n, 3, 3) [m], at t = 0
    kind = MESH

    def __post_init__(self):
        tri = np.asarray(self.triangles, dtype=np.float64)
        if tri.ndim != 3 or tri.shape[1:] != (3, 3) or tri.shape[0] == 0:
            raise ValueError("mesh: triangles must have shape (n, 3, 3) with n >= 1")
        self.triangles = np.ascontiguousarray(tri)

    @classmethod
    def from_stl(cls, path, scale: float = 1.0, offset=(0.0, 0.0, 0.0), **kw):
        from .stl import read_stl
        return cls(triangles=read_stl(path) * scale + np.asarray(offset, float), **kw)

    def geometry(self):
        lo = self.triangles.reshape(-1, 3).min(axis=0)
        hi = self.triangles.reshape(-1, 3).max(axis=0)
        return np.r_[lo, hi]
