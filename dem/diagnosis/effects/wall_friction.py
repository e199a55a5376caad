"""Particle-tray-wall friction different from the stainless-steel values.

The calibrated set uses one particle-steel interaction (D = 0.25) for the head and the cell;
real plug trays are plastic.  The cell walls get their own material "tray"
(``SimulationOptions.tray_wall``); the head stays steel.  Prior: 0.25 (the steel value) to 0.8
(a wide range: no measured value for moist substrate on tray plastic is known to us).
"""
from . import Effect, EffectParameter


class WallFriction(Effect):
    name = "wall_friction"
    description = "particle-tray-wall sliding friction different from the steel value"
    signature = "a broad shift over the whole hole, growing faster than linearly with depth"
    parameters = (
        EffectParameter("tray_wall_sliding_friction", "-", 0.25, 0.8, "particle-tray-wall sliding friction"),
    )

    def _modify(self, opts, values):
        f = opts.parameters["factors"]
        opts.tray_wall = {"sliding_friction": values["tray_wall_sliding_friction"],
                          "rolling_friction": f["E"], "restitution": f["F"]}


EFFECT = WallFriction()
