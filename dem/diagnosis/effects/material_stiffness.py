"""Distinct shear moduli for peat, perlite and vermiculite.

Xia et al. (2025) gave all three materials G = 10 MPa and name this as a likely cause of the
remaining gap.  Peat (organic, fibrous, compressible) is taken softer, perlite (expanded
volcanic glass) stiffer; vermiculite keeps the baseline value.  The simulator receives one
material per template (``SimulationOptions.template_materials``).
"""
from . import Effect, EffectParameter


class MaterialStiffness(Effect):
    name = "material_stiffness"
    description = "separate shear moduli for peat, perlite and vermiculite instead of one 10 MPa"
    signature = "elastic rebound proportional to the local indentation: centre, growing with depth"
    parameters = (
        EffectParameter("peat_shear_modulus_Pa", "Pa", 1.0e7, 2.0e6, "shear modulus of peat", "log"),
        EffectParameter("perlite_shear_modulus_Pa", "Pa", 1.0e7, 5.0e7, "shear modulus of perlite",
                        "log"),
    )

    def _modify(self, opts, values):
        p = opts.parameters
        nu, rho = p.get("poisson_ratio", 0.4), p.get("density_kg_m3", 632.0)
        g0 = p.get("shear_modulus_Pa", 1.0e7)
        opts.template_materials = {
            "peat": {"shear_modulus_Pa": values["peat_shear_modulus_Pa"], "poisson_ratio": nu,
                     "density_kg_m3": rho},
            "perlite": {"shear_modulus_Pa": values["perlite_shear_modulus_Pa"], "poisson_ratio": nu,
                        "density_kg_m3": rho},
            "vermiculite": {"shear_modulus_Pa": g0, "poisson_ratio": nu, "density_kg_m3": rho},
        }


EFFECT = MaterialStiffness()
