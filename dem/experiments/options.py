"""What a press run can take beyond a parameter set (:class:`SimulationOptions`: the diagnosis'
effects produce them) and how the engine receives it.

* :func:`interaction_table` — the engine's :class:`dem.materials.InteractionTable` with one
  material per substrate template ("peat", "perlite", "vermiculite"), "steel" for the head and
  "tray" for the cell walls.  Without options every template material equals the parameter
  set's shared material and "tray" equals "steel", so the table reproduces
  :func:`dem.substrate.interaction_table` pair by pair (tested).
* :func:`templates` — the substrate templates of :func:`dem.substrate.templates` with their
  ``material`` pointing at the per-template materials, and peat as a clump when
  ``peat_shape`` is set.
* :func:`wall_material` — "tray" for cell walls, "steel" for the head.

``contact_law`` (EEPA) gives the particle–particle pairs the kernel's EEPA normal law with the
values the effect wrote into the parameter set's ``eepa_*`` extras (so coarse-graining scales
them with the set, :func:`dem.experiments.common.scaled_parameters`); walls keep Hertz.
``bonds`` become the engine's parallel bonds (:mod:`dem.engine.bonding`), formed between the
touching particles of the settled bed just before the head moves (:func:`bond_law`; the bed
itself does not depend on them, so runs with other bond values share it).
:func:`unsupported_by_engine` names what the engine does not run (nothing of the seven
effects today) so that no substitute is simulated silently.
:func:`engine_options` checks options before a DEM run (:func:`dem.experiments.pressing.run_press`
``simulation_options=``): every field and value, the kernel's support, and that the options
belong to the parameter set being simulated.

EPSD rolling resistance (``rolling_model``) needs no option: it travels in the parameter set's
extras (``rolling_model = "epsd"``, ``rolling_damping``) and both tables give the particle pairs
the kernel's rolling model 2 (:data:`dem.materials.ROLLING_MODELS`).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from functools import lru_cache
from typing import Mapping

import numpy as np

from ..materials import Interaction, InteractionTable, Material
from ..parameter_sets import ParameterSet, load_parameters
from ..particles import ClumpTemplate
from ..substrate import contact_forms, particle_interaction
from ..substrate import templates as substrate_templates


@dataclass
class SimulationOptions:
    """What a simulator receives for one (parameter set, effect, effect parameters).

    ``parameters``: the modified parameter set as a dict loadable by
    :func:`dem.parameter_sets.load_parameters` (unchanged for effects that need more).
    Options beyond a parameter set (None / empty when the effect does not use them):

    * ``template_materials``: template name -> {"shear_modulus_Pa", "poisson_ratio",
      "density_kg_m3"}: a separate material per substrate template (peat, perlite,
      vermiculite) instead of the shared "substrate" material;
    * ``tray_wall``: {"sliding_friction", "rolling_friction", "restitution"}: the cell walls get
      their own material "tray" with this particle–wall interaction (the head stays steel);
    * ``contact_law``: {"model": "eepa", "contact_plasticity_ratio", "slope_exp",
      "pull_off_force_N", "adhesive_stiffness_N_m", "tensile_exp",
      "tangential_stiff_multiplier"} (:mod:`dem.contact.eepa`);
    * ``bonds``: {"normal_stiffness_N_m3", "shear_stiffness_N_m3", "critical_normal_stress_Pa",
      "critical_shear_stress_Pa", "radius_multiplier"} (:mod:`dem.contact.bonds`), bonds formed
      between touching neighbours in the settled bed before pressing;
    * ``peat_shape``: {"clump": "peat_clump", "aspect_ratio"} — peat as a clump
      (:func:`dem.experiments.options.peat_clump`) instead of one sphere.

    (:func:`dem.experiments.options.interaction_table` and (:func:`dem.experiments.options.templates`
    turn these into the engine's InteractionTable and particle templates.
    """

    parameters: dict
    effect: str = "none"
    effect_parameters: dict = field(default_factory=dict)
    template_materials: dict = field(default_factory=dict)
    tray_wall: dict | None = None
    contact_law: dict | None = None
    bonds: dict | None = None
    peat_shape: dict | None = None

    def requires(self) -> list[str]:
        """Names of the options beyond a parameter set that are in use."""
        out = []
        for key in ("template_materials", "tray_wall", "contact_law", "bonds", "peat_shape"):
            if getattr(self, key):
                out.append(key)
        return out

    def parameter_set(self) -> ParameterSet:
        return load_parameters(self.parameters)

    def to_dict(self) -> dict:
        return asdict(self)

TEMPLATE_NAMES = ("peat", "perlite", "vermiculite")
#: what the DEM kernel runs: the options of SimulationOptions.requires() it supports, plus EPSD
#: rolling resistance (carried by the parameter set, not by an option)
ENGINE_FEATURES = frozenset({"template_materials", "tray_wall", "peat_shape", "rolling_model", "contact_law",
                             "bonds"})
BOND_FIELDS = ("normal_stiffness_N_m3", "shear_stiffness_N_m3", "critical_normal_stress_Pa",
               "critical_shear_stress_Pa", "radius_multiplier")
CONTACT_LAW_FIELDS = ("model", "contact_plasticity_ratio", "pull_off_force_N", "slope_exp", "tensile_exp",
                      "tangential_stiff_multiplier", "adhesive_stiffness_N_m")
MATERIAL_FIELDS = ("shear_modulus_Pa", "poisson_ratio", "density_kg_m3")
TRAY_WALL_FIELDS = ("sliding_friction", "rolling_friction", "restitution")
#: options that change the settled bed (and so belong in its cache key); bonds are formed after
#: the bed has settled
BED_OPTIONS = ("template_materials", "tray_wall", "peat_shape", "contact_law")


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
    pp = particle_interaction(ps, eepa=True if opts.contact_law else None)
    ps_steel = Interaction(f["D"], f["E"], f["F"], **contact_forms(ps))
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


def bond_law(opts: SimulationOptions | None, size_scale: float = 1.0):
    """The :class:`dem.engine.bonding.ParallelBondLaw` of ``opts.bonds`` for particles
    coarse-grained by ``size_scale`` s (stiffness per area / s, so that a bond's force ~ s^2 like
    the contact forces; critical stresses unchanged), or None when there are no bonds (no option,
    or zero normal stiffness or strength: bonds that carry nothing)."""
    from ..engine.bonding import ParallelBondLaw
    b = (opts.bonds if opts is not None else None) or {}
    if not b or float(b.get("normal_stiffness_N_m3", 0.0)) == 0.0 or float(b.get("critical_normal_stress_Pa", 0.0)) == 0.0:
        return None
    try:
        return ParallelBondLaw(float(b["normal_stiffness_N_m3"]) / size_scale,
                               float(b.get("shear_stiffness_N_m3", 0.5 * b["normal_stiffness_N_m3"])) / size_scale,
                               float(b["critical_normal_stress_Pa"]),
                               float(b.get("critical_shear_stress_Pa", 0.5 * b["critical_normal_stress_Pa"])),
                               float(b.get("radius_multiplier", 1.0)))
    except ValueError as exc:
        raise ValueError(f"simulation_options.{exc}") from None


def unsupported_by_engine(opts: SimulationOptions) -> list[str]:
    """Options the DEM kernel cannot run (none of the seven effects' options today)."""
    return [k for k in opts.requires() if k not in ENGINE_FEATURES]


def bed_options(opts: SimulationOptions) -> dict:
    """The part of ``opts`` that changes the settled bed (materials, walls, shape, contact law)."""
    return {k: getattr(opts, k) for k in BED_OPTIONS}


def _coerce(opts) -> SimulationOptions:
    if isinstance(opts, SimulationOptions):
        return opts
    if isinstance(opts, Mapping):
        known = {f.name for f in fields(SimulationOptions)}
        unknown = sorted(set(opts) - known)
        if unknown:
            raise ValueError(f"simulation_options: unknown field(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
        if "parameters" not in opts:
            raise ValueError("simulation_options.parameters is missing (the baseline parameter set)")
        return SimulationOptions(**dict(opts))
    raise ValueError(f"simulation_options = {opts!r}: expected SimulationOptions or a dict of its fields")


def _check_keys(where: str, d, allowed) -> None:
    if not isinstance(d, Mapping):
        raise ValueError(f"{where} = {d!r}: expected a dict with keys from {', '.join(allowed)}")
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}")


def _same_set(a: ParameterSet, b: ParameterSet) -> bool:
    return (a.contact_model == b.contact_model and dict(a.factors) == dict(b.factors)
            and dict(a.extras) == dict(b.extras))


def engine_options(opts, parameter_set=None) -> SimulationOptions | None:
    """Check ``opts`` (a :class:`SimulationOptions` or a dict of its fields) for a DEM run.

    Returns the options, or ``None`` when they ask for nothing beyond the parameter set (the
    run is then the default one).  Raises ValueError naming the field and its allowed values for
    an unknown field, a bad value, an option the kernel does not run (EEPA ``contact_law``,
    ``bonds``: no substitute is simulated) or, when ``parameter_set`` is given, options that
    were made for another parameter set."""
    opts = _coerce(opts)
    tm = opts.template_materials or {}
    _check_keys("simulation_options.template_materials", tm, TEMPLATE_NAMES)
    base = _ps(opts).extras
    for name, m in tm.items():
        _check_keys(f"simulation_options.template_materials.{name}", m, MATERIAL_FIELDS)
        v = {k: float(m.get(k, base.get(k, d))) for k, d in zip(MATERIAL_FIELDS, (1e7, 0.4, 632.0))}
        Material(f"simulation_options.template_materials.{name}", v["shear_modulus_Pa"], v["poisson_ratio"],
                 v["density_kg_m3"])
    if opts.tray_wall:
        _check_keys("simulation_options.tray_wall", opts.tray_wall, TRAY_WALL_FIELDS)
        for k, v in opts.tray_wall.items():
            try:
                Interaction(**{k: float(v)})
            except ValueError as exc:
                raise ValueError(f"simulation_options.tray_wall.{exc}") from None
    if opts.peat_shape:
        _check_keys("simulation_options.peat_shape", opts.peat_shape, ("clump", "aspect_ratio"))
        if opts.peat_shape.get("clump", "peat_clump") != "peat_clump":
            raise ValueError(f"simulation_options.peat_shape.clump = {opts.peat_shape['clump']!r}; "
                             f"allowed: peat_clump")
        if "aspect_ratio" not in opts.peat_shape:
            raise ValueError("simulation_options.peat_shape.aspect_ratio is missing (allowed range [1, 3])")
        ar = opts.peat_shape["aspect_ratio"]
        if not (isinstance(ar, (int, float)) and 1.0 <= float(ar) <= 3.0):
            raise ValueError(f"simulation_options.peat_shape.aspect_ratio = {ar!r} is outside the allowed "
                             f"range [1, 3]")
    if opts.contact_law:
        law = opts.contact_law
        _check_keys("simulation_options.contact_law", law, CONTACT_LAW_FIELDS)
        if law.get("model") != "eepa":
            raise ValueError(f"simulation_options.contact_law.model = {law.get('model')!r}; allowed: eepa")
        if law.get("adhesive_stiffness_N_m") is not None:
            raise ValueError("simulation_options.contact_law.adhesive_stiffness_N_m: only None (no adhesive "
                             "branch; the unloading line runs down to the adhesion floor) is run")
        ps = _ps(opts)
        for k in ("contact_plasticity_ratio", "pull_off_force_N", "slope_exp", "tensile_exp",
                  "tangential_stiff_multiplier"):
            if k in law and law[k] is not None and ps.extras.get(f"eepa_{k}") != law[k] and not (
                    k == "contact_plasticity_ratio" and abs(ps.extras.get(f"eepa_{k}", -1) - law[k]) < 1e-9):
                raise ValueError(f"simulation_options.contact_law.{k} = {law[k]!r} differs from the parameter "
                                 f"set's eepa_{k} = {ps.extras.get(f'eepa_{k}')!r}; the set's value is what runs")
        particle_interaction(ps, eepa=True)      # validates the values (named field, allowed range)
    if opts.bonds:
        _check_keys("simulation_options.bonds", opts.bonds, BOND_FIELDS)
        for k in ("normal_stiffness_N_m3", "critical_normal_stress_Pa"):
            if k not in opts.bonds:
                raise ValueError(f"simulation_options.bonds.{k} is missing (allowed range [0, inf))")
        bond_law(opts)                           # validates the values (named field, allowed range)
    missing = unsupported_by_engine(opts)
    if missing:
        what = {"contact_law": "contact_law (EEPA, dem.contact.eepa)", "bonds": "bonds (dem.contact.bonds)"}
        raise ValueError(f"simulation_options: {', '.join(what.get(k, k) for k in missing)} not run by the "
                         f"DEM kernel yet; it runs: {', '.join(sorted(ENGINE_FEATURES))}; refusing to "
                         f"simulate a substitute")
    if parameter_set is not None and not _same_set(_ps(opts), load_parameters(parameter_set)):
        raise ValueError("simulation_options.parameters differ from the parameter set being simulated "
                         "(factors, contact model or extras); build the options for that set")
    return opts if opts.requires() else None
