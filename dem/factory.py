"""Particle insertion: templates with per-template size scaling, placed without
overlap in a region at a given rate.

A :class:`Template` is a sphere of a reference diameter or a rigid clump, with
a uniform random scale factor in ``scale_range`` (the paper's rule: peat
0.375–1.56, vermiculite 0.375–2.5 of 0.8 mm; perlite 0.6–2 of the 1 mm flake).
The :class:`Factory` picks templates by count fractions or by mass fractions
(probability of template k proportional to w_k / E[m_k], E[m_k] = rho V_k
E[s^3]), draws a random position in its region and a random orientation, and
keeps the candidate only if it overlaps no particle already present and none
inserted in the same batch.  Insertion happens in batches every
``interval_s`` so that ``rate_per_s`` particles per second arrive on average.
A factory ``paced_by`` another never runs ahead of it by more than ``pace_slack``
of its total: factories of a mix stay mixed in time even when one of them (large
clumps in a crowded region) finds room slowly.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .particles import ClumpTemplate


@dataclass(frozen=True)
class Template:
    name: str
    material: str
    diameter: float | None = None              # sphere template [m]
    clump: ClumpTemplate | None = None         # or a clump template
    scale_range: tuple = (1.0, 1.0)
    fraction: float = 1.0                      # count or mass fraction (normalised)

    def __post_init__(self):
        if (self.diameter is None) == (self.clump is None):
            raise ValueError(f"template {self.name}: give exactly one of diameter or clump")
        lo, hi = self.scale_range
        if not 0 < lo <= hi:
            raise ValueError(f"template {self.name}: scale_range {self.scale_range} must satisfy 0 < low <= high")
        if not self.fraction >= 0:
            raise ValueError(f"template {self.name}: fraction must be >= 0")

    def reference_volume(self) -> float:
        if self.clump is None:
            return math.pi / 6.0 * self.diameter ** 3
        return self.clump.mass_properties().volume

    def mean_cube_scale(self) -> float:
        lo, hi = self.scale_range
        return lo ** 3 if hi == lo else (hi ** 4 - lo ** 4) / (4.0 * (hi - lo))

    def smallest_sphere_radius(self) -> float:
        r = 0.5 * self.diameter if self.clump is None else float(self.clump.radii.min())
        return r * self.scale_range[0]

    def bounding_radius(self, scale: float) -> float:
        if self.clump is None:
            return 0.5 * self.diameter * scale
        c = self.clump
        centre = c.mass_properties().centre
        return scale * float(np.max(np.linalg.norm(c.offsets - centre, axis=1) + c.radii))


@dataclass
class BoxRegion:
    lo: tuple
    hi: tuple

    def sample(self, rng, margin):
        lo = np.asarray(self.lo, float) + margin
        hi = np.asarray(self.hi, float) - margin
        if np.any(hi <= lo):
            return None
        return rng.uniform(lo, hi)


@dataclass
class CylinderRegion:
    centre_xy: tuple
    radius: float
    z_lo: float
    z_hi: float

    def sample(self, rng, margin):
        r = self.radius - margin
        if r <= 0 or self.z_hi - self.z_lo <= 2 * margin:
            return None
        rho = r * math.sqrt(rng.uniform())
        phi = rng.uniform(0, 2 * math.pi)
        return np.array([self.centre_xy[0] + rho * math.cos(phi), self.centre_xy[1] + rho * math.sin(phi),
                         rng.uniform(self.z_lo + margin, self.z_hi - margin)])


@dataclass
class Factory:
    """Insert ``total`` particles (``by='count'``) or ``total`` kg (``by='mass'``)
    at ``rate_per_s`` (particles/s, or kg/s with ``by='mass'``)."""

    templates: list
    region: object
    total: float
    by: str = "count"
    rate_per_s: float = 1e4
    start_s: float = 0.0
    interval_s: float = 0.01
    seed: int = 0
    velocity: tuple = (0.0, 0.0, 0.0)
    attempts_per_particle: int = 30
    #: another factory whose progress caps this one's: this factory's inserted fraction of its
    #: total stays within ``pace_slack`` of the leader's (keeps a mix of factories mixed in time
    #: when the leader's large particles find room more slowly)
    paced_by: "Factory | None" = field(default=None, repr=False)
    pace_slack: float = 0.05
    inserted_count: int = 0
    inserted_mass: float = 0.0
    #: particle ids this factory made, as half-open ranges [lo, hi) (one per batch)
    id_ranges: list = field(default_factory=list)
    next_time: float | None = None
    _rng: np.random.Generator = field(default=None, repr=False)

    def __post_init__(self):
        if self.by not in ("count", "mass"):
            raise ValueError(f"factory: by = {self.by!r}; allowed: count, mass")
        if not self.total > 0:
            raise ValueError("factory: total must be > 0")
        if not self.rate_per_s > 0 or not self.interval_s > 0:
            raise ValueError("factory: rate_per_s and interval_s must be > 0")
        w = np.array([t.fraction for t in self.templates], float)
        if w.size == 0 or w.sum() <= 0:
            raise ValueError("factory: template fractions must not all be zero")
        self._weights = w / w.sum()
        self._rng = np.random.default_rng(self.seed)
        if self.next_time is None:
            self.next_time = self.start_s
        self.failed_attempts = 0

    # ------------------------------------------------------------- schedule
    @property
    def inserted(self) -> float:
        return self.inserted_count if self.by == "count" else self.inserted_mass

    @property
    def done(self) -> bool:
        return self.inserted >= self.total * (1 - 1e-12)

    def prime(self, sim):
        """Make sure the time step suits the smallest particle this factory makes."""
        rmin = min(t.smallest_sphere_radius() for t in self.templates)
        sim._check_dt(radius=rmin, material=sim.table.index(self.templates[0].material))

    def steps_until_next(self, sim) -> int:
        if self.done:
            return 1 << 60
        return max(1, int(math.ceil((self.next_time - sim.time) / sim.dt - 1e-9)))

    def _probabilities(self, sim):
        if self.by == "count":
            return self._weights
        rho = np.array([sim.table.materials[sim.table.index(t.material)].density for t in self.templates])
        mean_mass = np.array([t.reference_volume() * t.mean_cube_scale() for t in self.templates]) * rho
        p = self._weights / mean_mass
        return p / p.sum()

    def insert_due(self, sim) -> int:
        """Insert the batch due at the current time, if any; returns how many."""
        if sim.dt is None:
            self.prime(sim)
        if self.done or sim.time + 0.5 * sim.dt < self.next_time:
            return 0
        elapsed = self.next_time - self.start_s + self.interval_s
        target = min(self.total, self.rate_per_s * elapsed)
        lead = self.paced_by
        if lead is not None and not lead.done:
            target = min(target, self.total * (lead.inserted / lead.total + self.pace_slack))
        placed = self._insert_batch(sim, target)
        self.next_time += self.interval_s
        return placed

    # ------------------------------------------------------------ placement
    def _insert_batch(self, sim, target):
        rng = self._rng
        probs = self._probabilities(sim)
        r_exist = sim.a["radius"]
        tree = cKDTree(sim.a["pos"]) if sim.n else None
        r_exist_max = float(r_exist.max()) if sim.n else 0.0
        rho = {t.material: sim.pair["density"][sim.table.index(t.material)] for t in self.templates}
        new_centres, new_radii, spheres, clumps = [], [], [], []
        placed = failures = 0
        while self.inserted < target * (1 - 1e-12):
            # draw the template first and keep it until it is placed, so that a
            # crowded region does not bias the mix towards small particles
            k = int(rng.choice(len(self.templates), p=probs))
            tpl = self.templates[k]
            for _ in range(self.attempts_per_particle):
                scale = rng.uniform(*tpl.scale_range)
                centre = self.region.sample(rng, tpl.bounding_radius(scale))
                if centre is None:
                    raise ValueError(f"factory: region too small for template {tpl.name} at scale {scale:.3g}")
                quat = _random_quaternion(rng)
                sc, sr = _sphere_set(tpl, scale, centre, quat)
                if _free(sc, sr, tree, r_exist, r_exist_max, new_centres, new_radii):
                    break
                failures += 1
            else:
                break                   # the region is full for now; the rest waits for the next batch
            if tpl.clump is None:
                spheres.append((k, centre, sr[0]))
                mass = rho[tpl.material] * math.pi / 6.0 * (2.0 * sr[0]) ** 3
            else:
                clumps.append((k, centre, quat, scale))
                mass = rho[tpl.material] * tpl.clump.mass_properties().volume * scale ** 3
            new_centres.extend(sc)
            new_radii.extend(sr)
            self.inserted_count += 1
            self.inserted_mass += float(mass)
            placed += 1
        self.failed_attempts += failures
        vel = np.asarray(self.velocity, float)
        id_lo = sim._next_id
        for k, tpl in enumerate(self.templates):
            mine = [s for s in spheres if s[0] == k]
            if mine:
                sim.add_spheres(np.array([s[1] for s in mine]), np.array([s[2] for s in mine]), tpl.material,
                                velocities=vel)
            mine = [c for c in clumps if c[0] == k]
            if mine:
                sim.add_clumps(tpl.clump, np.array([c[1] for c in mine]), tpl.material,
                               orientations=np.array([c[2] for c in mine]), scales=np.array([c[3] for c in mine]),
                               velocities=vel)
        if sim._next_id > id_lo:
            self.id_ranges.append((int(id_lo), int(sim._next_id)))
        return placed

    def owns(self, ids) -> np.ndarray:
        """Which of the particle ``ids`` this factory inserted (boolean mask)."""
        ids = np.asarray(ids)
        mine = np.zeros(ids.shape, dtype=bool)
        for lo, hi in self.id_ranges:
            mine |= (ids >= lo) & (ids < hi)
        return mine

    def mass_present(self, sim) -> float:
        """Mass [kg] of this factory's particles still in ``sim`` (a clump counted once, by
        its body mass)."""
        a = sim.a
        mine = self.owns(a["id"])
        free = mine & (a["clump"] < 0)
        bodies = np.unique(a["clump"][mine & (a["clump"] >= 0)])
        return float(a["mass"][free].sum() + a["body_mass"][bodies].sum())

    # --------------------------------------------------------- checkpoints
    def state_json(self) -> str:
        return json.dumps({"inserted_count": self.inserted_count, "inserted_mass": self.inserted_mass,
                           "next_time": self.next_time, "rng": self._rng.bit_generator.state,
                           "id_ranges": self.id_ranges})

    def load_state_json(self, text: str):
        d = json.loads(text)
        self.inserted_count, self.inserted_mass = d["inserted_count"], d["inserted_mass"]
        self.next_time = d["next_time"]
        self._rng.bit_generator.state = d["rng"]
        self.id_ranges = [tuple(r) for r in d.get("id_ranges", [])]


def _random_quaternion(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _sphere_set(tpl: Template, scale, centre, quat):
    if tpl.clump is None:
        return [centre], [0.5 * tpl.diameter * scale]
    from .engine.integrator import rotation_matrix
    R = np.empty((3, 3))
    rotation_matrix(quat, R)
    props = tpl.clump.mass_properties()
    offs = (tpl.clump.offsets - props.centre) * scale @ R.T
    return list(centre + offs), list(tpl.clump.radii * scale)


def _free(centres, radii, tree, r_exist, r_exist_max, new_c, new_r):
    """True if none of the spheres (centres, radii) overlaps a present or batch sphere."""
    nc = np.asarray(new_c).reshape(-1, 3)
    nr = np.asarray(new_r)
    for c, r in zip(centres, radii):
        if tree is not None:
            near = tree.query_ball_point(c, r + r_exist_max)
            if near:
                d = np.linalg.norm(tree.data[near] - c, axis=1)
                if np.any(d < r + r_exist[near]):
                    return False
        if nr.size and np.any(np.sum((nc - c) ** 2, axis=1) < (r + nr) ** 2):
            return False
    return True
