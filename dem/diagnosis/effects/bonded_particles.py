"""Parallel bonds between neighbouring particles that break at critical stresses.

Law: :mod:`dem.contact.bonds` (Potyondy & Cundall 2004).  Bonds are formed between touching
neighbours of the settled bed before pressing.  Prior: from no bonds to the earlier Cui set's
values (normal stiffness 1e8 N/m3, critical normal stress 3e4 Pa); shear stiffness and critical
shear stress follow in Cui's ratios (1/2 of the normal values); bond radius multiplier 1.
"""
from . import Effect, EffectParameter


class BondedParticles(Effect):
    name = "bonded_particles"
    description = "elastic parallel bonds between neighbours, breaking at critical normal/shear stress"
    signature = "spring-back of the bonded network, saturating where bonds break: flank and centre"
    parameters = (
        EffectParameter("bond_normal_stiffness_N_m3", "N/m3", 0.0, 1.0e8, "bond normal stiffness per area"),
        EffectParameter("bond_critical_normal_stress_Pa", "Pa", 0.0, 3.0e4, "bond critical normal stress"),
    )

    def _modify(self, opts, values):
        kn = values["bond_normal_stiffness_N_m3"]
        sc = values["bond_critical_normal_stress_Pa"]
        opts.bonds = {"normal_stiffness_N_m3": kn, "shear_stiffness_N_m3": 0.5 * kn,
                      "critical_normal_stress_Pa": sc, "critical_shear_stress_Pa": 0.5 * sc,
                      "radius_multiplier": 1.0}


EFFECT = BondedParticles()
