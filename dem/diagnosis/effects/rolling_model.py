"""Elastic-plastic spring-dashpot rolling resistance (EPSD, Ai et al. 2011) instead of CDT.

The engine has it already: parameter-set extras ``rolling_model = "epsd"`` and
``rolling_damping`` (viscous damping ratio eta_r).  Switching the model is discrete: strength 0
is the baseline CDT model; any strength > 0 is EPSD with eta_r = strength (prior [0, 1]; Ai et
al. used 0.3).  ``continuous_at_zero = False`` tells the diagnosis to fit on the EPSD branch only.
"""
from . import Effect, EffectParameter


class RollingModel(Effect):
    name = "rolling_model"
    description = "EPSD rolling resistance (rolling spring + dashpot) instead of constant torque"
    signature = "rolling spring-back on the flanks and steadier walls near the rim"
    continuous_at_zero = False
    parameters = (
        EffectParameter("epsd_rolling_damping", "-", 0.0, 1.0, "EPSD rolling viscous damping ratio"),
    )

    def _modify(self, opts, values):
        opts.parameters["rolling_model"] = "epsd"
        opts.parameters["rolling_damping"] = values["epsd_rolling_damping"]


EFFECT = RollingModel()
