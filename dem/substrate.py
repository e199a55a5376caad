"""The sowing substrate of Xia et al. (2025): materials, interaction table and
particle templates built from a parameter set (factors A–G + extras).

peat : perlite : vermiculite = 6 : 3 : 1 by mass; peat and vermiculite are
single spheres of reference diameter 0.8 mm scaled by U(0.375, 1.56) and
U(0.375, 2.5); perlite is the 8-sphere flake (1 mm spheres, see
:func:`dem.particles.perlite_flake`) scaled by U(0.6, 2).  All three share
G = 10 MPa, nu = 0.4, rho = 632 kg/m3 unless the parameter set says otherwise;
walls are stainless steel.
"""
from __future__ import annotations

import dataclasses

from .contact.law import EDEM_FORMS
from .factory import Template
from .materials import Interaction, InteractionTable, Material
from .parameter_sets import ParameterSet, load_parameters
from .particles import perlite_flake

#: the wall material of the funnel test's table when it differs from the funnel's steel
TABLE_MATERIAL = "table"

#: the paper's particle counts for the repose test (peat, perlite, vermiculite)
PAPER_COUNTS = {"peat": 75_000, "perlite": 2_500, "vermiculite": 12_500}
MASS_RATIO = {"peat": 6.0, "perlite": 3.0, "vermiculite": 1.0}


def materials_from(params: ParameterSet) -> tuple[Material, Material]:
    x = {**params.extras}
    particle = Material("substrate", x.get("shear_modulus_Pa", 10e6), x.get("poisson_ratio", 0.4),
                        x.get("density_kg_m3", 632.0))
    steel = Material.from_youngs("steel", x.get("wall_youngs_modulus_Pa", 193e9), x.get("wall_poisson_ratio", 0.3),
                                 x.get("wall_density_kg_m3", 7850.0))
    return particle, steel


#: the contact model of parameter sets that use the EEPA normal law
EEPA_MODEL = "edinburgh_elasto_plastic_adhesion"
#: the EEPA values a set must give (the others default: slope 1.5, tensile 1, Mindlin tangential)
EEPA_REQUIRED = ("eepa_contact_plasticity_ratio", "eepa_pull_off_force_N")


def particle_interaction(params: ParameterSet, eepa: bool | None = None) -> Interaction:
    """The particle–particle :class:`Interaction` of a parameter set: Hertz–Mindlin with JKR
    surface energy G, or, for an EEPA set (``eepa`` None: decided by the contact model), the
    EEPA normal law with the set's ``eepa_*`` extras and G as its surface energy."""
    f, x = params.factors, params.extras
    it = Interaction(f["A"], f["B"], f["C"], surface_energy=f["G"], **contact_forms(params))
    if eepa is None:
        eepa = params.contact_model == EEPA_MODEL
    if not eepa:
        return it
    missing = [k for k in EEPA_REQUIRED if x.get(k) is None]
    if missing:
        raise ValueError(f"parameter set {params.name!r}: the EEPA law needs {', '.join(missing)}")
    try:
        return it.with_(normal_model="eepa", plasticity_ratio=float(x["eepa_contact_plasticity_ratio"]),
                        pull_off_force=float(x["eepa_pull_off_force_N"]),
                        slope_exp=float(x.get("eepa_slope_exp") or 1.5),
                        tensile_exp=float(x.get("eepa_tensile_exp") or 1.0),
                        tangential_stiff_multiplier=x.get("eepa_tangential_stiff_multiplier"))
    except ValueError as exc:
        raise ValueError(f"parameter set {params.name!r}: EEPA {exc}") from None


def contact_forms(params: ParameterSet) -> dict:
    """The sub-model choices of a parameter set (:mod:`dem.contact.law`) as Interaction fields;
    the reference code's (EDEM's) forms where the set names none."""
    x = params.extras
    return {"rolling_model": x.get("rolling_model", EDEM_FORMS["rolling_model"]),
            "jkr_form": x.get("jkr_form", EDEM_FORMS["jkr_form"]),
            "rolling_load": x.get("rolling_load", EDEM_FORMS["rolling_load"]),
            "rolling_damping": x.get("rolling_damping", 0.3)}


def interaction_table(params) -> InteractionTable:
    """Interaction table for a parameter set name, file, dict or ParameterSet."""
    ps = load_parameters(params) if not isinstance(params, ParameterSet) else params
    ps.require_supported()
    f = ps.factors
    particle, steel = materials_from(ps)
    table_gamma = ps.extras.get("table_surface_energy_J_m2")
    extra = [dataclasses.replace(steel, name=TABLE_MATERIAL)] if table_gamma is not None else []
    table = InteractionTable([particle, steel, *extra])
    table.set("substrate", "substrate", particle_interaction(ps))
    # the paper gives one surface energy (G) and does not say whether its walls were cohesive:
    # by default they are not; ``wall_surface_energy_J_m2`` makes the particle-steel pair JKR
    wall_gamma = ps.extras.get("wall_surface_energy_J_m2") or 0.0
    wall = Interaction(f["D"], f["E"], f["F"], surface_energy=wall_gamma, **contact_forms(ps))
    table.set("substrate", "steel", wall)
    if extra:  # the funnel test's table as its own wall material: steel with its own surface energy
        table.set("substrate", TABLE_MATERIAL, wall.with_(surface_energy=table_gamma))
    return table


def templates(by: str = "mass", size_scale: float = 1.0, fractions: dict | None = None) -> list[Template]:
    """The three substrate templates.  ``size_scale`` > 1 coarse-grains every
    particle by that factor (documented per fidelity preset)."""
    if by not in ("mass", "count"):
        raise ValueError(f"by = {by!r}; allowed: mass, count")
    w = fractions or (MASS_RATIO if by == "mass" else PAPER_COUNTS)
    s = size_scale
    return [
        Template("peat", "substrate", diameter=0.8e-3 * s, scale_range=(0.375, 1.56), fraction=w["peat"]),
        Template("perlite", "substrate", clump=perlite_flake(1e-3 * s), scale_range=(0.6, 2.0), fraction=w["perlite"]),
        Template("vermiculite", "substrate", diameter=0.8e-3 * s, scale_range=(0.375, 2.5), fraction=w["vermiculite"]),
    ]
