"""How a DEM simulator receives an effect's :class:`SimulationOptions`.

* :func:`interaction_table` — the engine's :class:`dem.materials.InteractionTable` with one
  material per substrate template ("peat", "perlite", "vermiculite"), "steel" for the head and
  "tray" for the cell walls.  Without options every template material equals the parameter
  set's shared material and "tray" equals "steel", so the table reproduces
  :func:`dem.substrate.interaction_table` pair by pair (tested).
* :func:`templates` — the substrate templates of :func:`dem.substrate.templates` with their
  ``material`` pointing at the per-template materials, and peat as a clump when
  ``peat_shape`` is set.
* :func:`wall_material` — "tray" for cell walls, "steel" for the head.

``contact_law`` (EEPA) and ``bonds`` need kernel support; :func:`unsupported_by_engine` names
what the engine does not yet run so that no substitute is simulated silently.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ..materials import Interaction, InteractionTable, Material
from ..parameter_sets import ParameterSet, load_parameters
from ..particles import ClumpTemplate
from ..substrate import templates as substrate_templates
from .effects import SimulationOptions

TEMPLATE_NAMES = ("peat", "perlite", "vermiculite")
ENGINE_FEATURES = frozenset({"template_materials", "tray_wall", "peat_shape"})


def _ps(opts_or_params) -> ParameterSet:
    if isinstance(opts_or_params, SimulationOptions):
        return load_parameters(opts_or_params.parameters)
    return load_parameters(opts_or_params)


def interaction_table(opts: SimulationOptions, parameter_set=None) -> InteractionTable:
    """Interaction table for ``opts``; ``parameter_set`` (e.g. the coarse-grained set to
    simulate) overrides ``opts.parameters`` for the factor values."""
    ps = load_parameters(parameter_set) if parameter_set is not None else _ps(opts)
    x, f = ps.extras, ps.factors
    base = {"shear_modulus_Pa": x.get("shear_modulus_Pa", 1e7), "poisson_ratio": x.get("poisson_ratio", 0.4),
            "density_kg_m3": x.get("density_kg_m3", 632.0)}
    mats = []
    for name in TEMPLATE_NAMES:
        m = {**base, **opts.template_materials.get(name, {})}
        mats.append(Material(name, m["shear_modulus_Pa"], m["poisson_ratio"], m["density_kg_m3"]))
    steel = Material.from_youngs("steel", x.get("wall_youngs_modulus_Pa", 193e9), x.get("wall_poisson_ratio", 0.3),
                                 x.get("wall_density_kg_m3", 7850.0))
    tray = Material("tray", steel.shear_modulus, steel.poisson_ratio, steel.density)
    table = InteractionTable(mats + [steel, tray])
    rolling = x.get("rolling_model", "cdt")
    damping = x.get("rolling_damping", 0.3)
    pp = Interaction(f["A"], f["B"], f["C"], surface_energy=f["G"], rolling_model=rolling,
                     rolling_damping=damping)
    ps_steel = Interaction(f["D"], f["E"], f["F"], rolling_model=rolling, rolling_damping=damping)
    tw = opts.tray_wall or {}
    ps_tray = ps_steel.with_(sliding_friction=tw.get("sliding_friction", f["D"]),
                             rolling_friction=tw.get("rolling_friction", f["E"]),
                             restitution=tw.get("restitution", f["F"]))
    for i, a in enumerate(TEMPLATE_NAMES):
        for b in TEMPLATE_NAMES[i:]:
            table.set(a, b, pp)
        table.set(a, "steel", ps_steel)
        table.set(a, "tray", ps_tray)
    return table


def wall_material(wall_name: str) -> str:
    """Material of a pressing wall: the head is steel, the cell walls (``cell_*``) are tray."""
    return "tray" if wall_name.startswith("cell") else "steel"


@lru_cache(maxsize=32)
def _peat_clump_unit(aspect_ratio: float) -> ClumpTemplate:
    d = 1.0
    c = (aspect_ratio - 1.0) * d / 2.0
    t = ClumpTemplate("peat_clump", np.array([[-c, 0, 0], [0, 0, 0], [c, 0, 0]]), np.full(3, d / 2))
    vol = t.mass_properties(48).volume
    return t.scaled((math.pi / 6.0 / vol) ** (1.0 / 3.0))


def peat_clump(aspect_ratio: float, diameter: float = 0.8e-3) -> ClumpTemplate:
    """Three equal overlapping spheres in a row, length/width = ``aspect_ratio`` (>= 1), with the
    volume of a sphere of ``diameter`` [m]."""
    if not 1.0 <= aspect_ratio <= 3.0:
        raise ValueError(f"aspect_ratio = {aspect_ratio!r} is outside the allowed range [1, 3]")
    return _peat_clump_unit(round(float(aspect_ratio), 6)).scaled(diameter)


def templates(opts: SimulationOptions, by: str = "mass", size_scale: float = 1.0):
    """Substrate templates with per-template materials and, if set, clumped peat."""
    from dataclasses import replace
    out = []
    for t in substrate_templates(by, size_scale):
        t = replace(t, material=t.name)
        if t.name == "peat" and opts.peat_shape:
            t = replace(t, diameter=None,
                        clump=peat_clump(opts.peat_shape["aspect_ratio"], 0.8e-3 * size_scale))
        out.append(t)
    return out


def unsupported_by_engine(opts: SimulationOptions) -> list[str]:
    """Options the DEM kernel cannot run yet (contact_law: EEPA, bonds)."""
    return [k for k in opts.requires() if k not in ENGINE_FEATURES]
