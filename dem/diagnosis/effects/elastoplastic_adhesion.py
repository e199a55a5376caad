"""Edinburgh elasto-plastic adhesive contact (EEPA) instead of the elastic Hertz normal law.

Law: :mod:`dem.contact.eepa` (Morrissey 2013; Thakur et al. 2014).  Prior: from the elastic,
non-adhesive limit (lambda_p = 0, f0 = 0, which is Hertz) to the earlier Hu set's values
(lambda_p = 0.6, f0 = -0.002 N; slope exponent 1.5, tensile exponent 1, tangential stiffness
multiplier 0.4 held at Hu's values).  On the DEM the EEPA law replaces Hertz + JKR on the
particle pairs (the baseline's surface energy G becomes EEPA's adhesion floor, walls stay
Hertz), so strength 0 is Hertz without cohesion, not the baseline: the candidate is a change of
contact law.  The surrogate keeps the baseline's cohesion and adds EEPA's terms to it.
"""
from . import Effect, EffectParameter

HU = {"slope_exp": 1.5, "tensile_exp": 1.0, "tangential_stiff_multiplier": 0.4}


class ElastoplasticAdhesion(Effect):
    name = "elastoplastic_adhesion"
    description = "EEPA contact: plastic loading/unloading branches and a constant pull-off force"
    signature = ("less elastic recovery (deeper, in proportion to the indentation) plus an adhesive "
                 "lift confined to the tip, independent of depth")
    parameters = (
        EffectParameter("contact_plasticity_ratio", "-", 0.0, 0.6, "EEPA contact plasticity ratio"),
        EffectParameter("pull_off_force_N", "N", 0.0, -2.0e-3, "EEPA constant pull-off force f0"),
    )

    def _modify(self, opts, values):
        opts.contact_law = {"model": "eepa", **values, **HU, "adhesive_stiffness_N_m": None}
        opts.parameters.update({"eepa_contact_plasticity_ratio": max(values["contact_plasticity_ratio"], 1e-12),
                                "eepa_pull_off_force_N": values["pull_off_force_N"],
                                "eepa_slope_exp": HU["slope_exp"], "eepa_tensile_exp": HU["tensile_exp"],
                                "eepa_tangential_stiff_multiplier": HU["tangential_stiff_multiplier"]})


EFFECT = ElastoplasticAdhesion()
