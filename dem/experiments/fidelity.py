"""Fidelity presets of the two virtual experiments: what each costs and what it changes.

Source of the "paper" numbers: Xia et al. (2025), Agronomy 15(4):971 (repose test with
7.5e4 peat, 2.5e3 perlite, 1.25e4 vermiculite particles generated over 2.5 s, funnel outlet
150 mm above the table; pressing at 4, 6, 8 mm/s to 5, 10, 15 mm in a plug-tray cell).

The time step is 0.2 x the Rayleigh time of the smallest particle (peat at scale 0.375 of 0.8 mm,
radius 0.15 mm: dt ~ 8e-7 s at G = 10 MPa).  Three levers make a run affordable; every preset
states which it pulls and by how much:

* **coarse-graining** ``size_scale`` = s: every particle (template) is s times larger; the
  particle count for the same bulk volume drops by s^3 and the time step grows by s.  The JKR
  surface energy is multiplied by s (``cohesion_scaling = "linear"``), which keeps the bulk
  cohesive stress (pull-off force ~ gamma R over a contact area ~ R^2) unchanged (the usual
  coarse-graining rule for JKR cohesion, e.g. Thakur et al. 2016, Chem. Eng. Sci. 141:1;
  Chan & Washino 2018).  Friction, rolling friction and restitution are dimensionless and kept;
  the shear modulus is never changed.  What it changes: fewer particles across a pile flank or
  a hole wall (coarser contours), and the single-particle Bond number falls by 1/s.
* **fewer particles / smaller geometry**: a smaller pile (fewer particles than the paper) or a
  smaller drop height; a smaller plug-tray cell (quick only; it limits the allowed depth).
  The funnel outlet scales with s (``PAPER_OUTLET_RADIUS_M`` x s): a bottleneck a few particle
  diameters wide must stay as many diameters wide, or cohesive material arches over it.
* **faster press** ``press_speedup`` = k: the head moves k times faster than requested (the
  requested speed is recorded and the ANOVA uses it as the factor level).  Justified only by the
  speed independence of Z_S (paper: p = 0.53 for speed; see docs/convergence.md for the check).

``PRESETS[name]`` holds an :class:`Fidelity`; ``get_fidelity(name)`` validates the name.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

__all__ = ["AorPreset", "PressPreset", "Fidelity", "PRESETS", "get_fidelity", "presets_table", "costs_text",
           "depth_limits_text"]


@dataclass(frozen=True)
class AorPreset:
    """Funnel repose test.  Lengths in m, times in s."""

    size_scale: float            # coarse-graining factor s
    n_particles: int             # particles generated (counts split as the paper's 75:2.5:12.5)
    drop_height_m: float         # funnel outlet above the table (paper: 0.150)
    outlet_radius_m: float       # funnel outlet radius
    funnel_height_m: float       # height of the conical part
    funnel_half_angle_deg: float  # wall angle from the vertical
    generation_s: float          # time over which particles are generated (paper: 2.5 s)
    rest_speed_m_s: float        # at rest when sqrt(2 KE / M) falls below this
    max_sim_s: float             # give up (result flagged at_rest = False) after this
    pixel_size_m: float          # silhouette pixel of the measurement


@dataclass(frozen=True)
class PressPreset:
    """Plug-tray cell (truncated pyramid) and pressing head.  Lengths in m, times in s."""

    size_scale: float
    cell_top_m: float            # inner width at the top (square)
    cell_bottom_m: float         # inner width at the bottom
    cell_depth_m: float
    fill_fraction: float         # struck-off surface height / cell depth (the bed is rained 20 % higher, then struck off)
    head_radius_m: float         # cone base radius (100 deg cone: height = R / tan 50 deg)
    head_gap_m: float            # tip above the undisturbed surface at the start
    press_speedup: float         # simulated head speed = press_speedup x requested speed
    max_depth_mm: float          # deepest pressing this cell allows
    rest_speed_m_s: float
    settle_max_s: float          # bed: max time of raining + settling
    rest_max_s: float            # after the head has left: max time to rest

    @property
    def depth_limit_mm(self) -> float:
        """The deepest hole this preset presses [mm]: ``max_depth_mm``, and never below the
        cell's floor (the rule :func:`dem.experiments.pressing.validate_press_input` applies).
        ``max_depth_mm`` is also at most the height of the preset's default head (the 100 deg
        cone of ``head_radius_m``), which :func:`dem.experiments.pressing.run_press` checks."""
        return min(self.max_depth_mm, self.cell_depth_m * 1e3)


@dataclass(frozen=True)
class Fidelity:
    name: str
    aor: AorPreset
    press: PressPreset
    cost: str                    # what it costs on this machine (measured, docs/convergence.md)
    changes: str                 # what it changes relative to the paper
    cohesion_scaling: str = "linear"

    def to_dict(self) -> dict:
        return asdict(self)


_PAPER_CELL = dict(cell_top_m=47e-3, cell_bottom_m=23e-3, cell_depth_m=45e-3)

# The funnel outlet radius at the paper's particle size (the reference does not give it; 10 mm
# = 25 peat diameters across the outlet).  Coarse-grained presets scale it with the particles,
# so that the outlet stays as many particle diameters wide: with the 10 mm outlet kept at 2x
# coarse-graining, cohesive runs clogged the funnel (docs/calibration.md, docs/convergence.md).
PAPER_OUTLET_RADIUS_M = 10e-3

PRESETS: dict[str, Fidelity] = {
    "quick": Fidelity(
        name="quick",
        aor=AorPreset(size_scale=3.0, n_particles=600, drop_height_m=0.08, outlet_radius_m=3 * PAPER_OUTLET_RADIUS_M,
                      funnel_height_m=50e-3, funnel_half_angle_deg=30.0, generation_s=0.08,
                      rest_speed_m_s=0.01, max_sim_s=1.0, pixel_size_m=0.5e-3),
        press=PressPreset(size_scale=2.0, cell_top_m=24e-3, cell_bottom_m=14e-3, cell_depth_m=10e-3,
                          fill_fraction=0.9, head_radius_m=9e-3, head_gap_m=1.0e-3, press_speedup=20.0,
                          max_depth_mm=5.0, rest_speed_m_s=0.02, settle_max_s=0.3, rest_max_s=0.03),
        cost="about 15-40 s per run on one core after compilation",
        changes=("smoke test only: 600 particles coarse-grained 3x, 80 mm drop, outlet radius 30 mm "
                 "(10 mm x 3); pressing in a "
                 "24/14 x 10 mm cell (depth <= 5 mm) with 2x coarse-grained particles at 20x speed"),
    ),
    "standard": Fidelity(
        name="standard",
        # s = 1.5, not 2: the repose angle at s = 2 (23 +- 5 deg over three seeds) is not converged,
        # s = 1.5 and s = 1.25 agree (51 and 54 deg); docs/convergence.md.  7111 particles keep
        # the pile volume of 3000 at s = 2.
        aor=AorPreset(size_scale=1.5, n_particles=7111, drop_height_m=0.150, outlet_radius_m=1.5 * PAPER_OUTLET_RADIUS_M,
                      funnel_height_m=60e-3, funnel_half_angle_deg=30.0, generation_s=0.3,
                      rest_speed_m_s=0.01, max_sim_s=2.5, pixel_size_m=0.25e-3),
        press=PressPreset(size_scale=2.5, **_PAPER_CELL, fill_fraction=0.85, head_radius_m=20e-3,
                          head_gap_m=1.5e-3, press_speedup=20.0, max_depth_mm=16.0,
                          rest_speed_m_s=0.01, settle_max_s=0.6, rest_max_s=0.05),
        cost=("repose test ~10 min on 2 threads (~14 min on one); settled bed ~7 min once, then a few "
              "minutes per pressing run (docs/convergence.md)"),
        changes=("repose: 7111 particles coarse-grained 1.5x (a pile ~1/3 of the paper's volume), "
                 "outlet radius 15 mm (10 mm x 1.5), "
                 "the paper's 150 mm drop, generated over 0.3 s instead of 2.5 s; pressing: the "
                 "paper-sized 47/23 x 45 mm cell, particles coarse-grained 2.5x, head 20x faster"),
    ),
    "paper": Fidelity(
        name="paper",
        aor=AorPreset(size_scale=1.0, n_particles=90_000, drop_height_m=0.150, outlet_radius_m=PAPER_OUTLET_RADIUS_M,
                      funnel_height_m=80e-3, funnel_half_angle_deg=30.0, generation_s=2.5,
                      rest_speed_m_s=0.005, max_sim_s=6.0, pixel_size_m=0.1e-3),
        # max_depth_mm 16 as standard's (the same cell and head): the 100 deg cone of 20 mm radius
        # is 16.8 mm tall, and run_press refuses a hole deeper than the head (was 20: a 17-20 mm
        # press passed the spec and failed after its bed had settled)
        press=PressPreset(size_scale=1.0, **_PAPER_CELL, fill_fraction=0.85, head_radius_m=20e-3,
                          head_gap_m=1.0e-3, press_speedup=1.0, max_depth_mm=16.0,
                          rest_speed_m_s=0.005, settle_max_s=1.5, rest_max_s=0.5),
        cost=("repose ~4e11 and pressing ~5e11 particle-steps: at the 13 M particle-steps/s of the "
              "dense-bed benchmark on 2 threads about 8-11 h each on 2 cores; not run here"),
        changes="none intended: the paper's particle counts, sizes, drop height and press speeds",
    ),
}


def get_fidelity(name) -> Fidelity:
    """The preset ``name`` (a Fidelity passes through); unknown names raise ValueError."""
    if isinstance(name, Fidelity):
        return name
    if name not in PRESETS:
        raise ValueError(f"fidelity = {name!r} is unknown; allowed: {', '.join(PRESETS)}")
    return PRESETS[name]


def costs_text(presets=None) -> str:
    """What one run of each preset costs (their ``cost`` field), for help texts and the API."""
    names = list(presets or PRESETS)
    return "Cost per run: " + "; ".join(f"{n}: {PRESETS[n].cost}" for n in names)


def depth_limits_text() -> str:
    """The deepest hole of each preset, e.g. ``quick (0, 5], standard (0, 16], paper (0, 16] mm``."""
    return ", ".join(f"{n} (0, {f.press.depth_limit_mm:g}]" for n, f in PRESETS.items()) + " mm"


def presets_table() -> str:
    """Markdown table of the presets (for docs and --help)."""
    rows = ["| preset | repose: particles, s, drop | pressing: cell, s, speed-up | cost | changes |",
            "|---|---|---|---|---|"]
    for f in PRESETS.values():
        a, p = f.aor, f.press
        rows.append(f"| {f.name} | {a.n_particles}, {a.size_scale:g}x, {a.drop_height_m * 1e3:g} mm | "
                    f"{p.cell_top_m * 1e3:g}/{p.cell_bottom_m * 1e3:g} x {p.cell_depth_m * 1e3:g} mm, "
                    f"{p.size_scale:g}x, {p.press_speedup:g}x | {f.cost} | {f.changes} |")
    return "\n".join(rows)
