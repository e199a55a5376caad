"""Clumped (non-spherical) peat instead of single spheres.

Peat becomes a rigid clump of three overlapping spheres in a row
(:func:`dem.experiments.options.peat_clump`) with the given length/width aspect ratio and the
volume of the reference 0.8 mm sphere; the size scaling rule is kept.  Prior: aspect ratio 1
(a sphere, the baseline) to 2.
"""
from . import Effect, EffectParameter


class ParticleShape(Effect):
    name = "particle_shape"
    description = "peat as elongated three-sphere clumps instead of spheres"
    signature = "interlocking and dilatancy: heave near the rim, growing with depth"
    parameters = (
        EffectParameter("peat_aspect_ratio", "-", 1.0, 2.0, "peat clump length / width"),
    )

    def _modify(self, opts, values):
        opts.peat_shape = {"clump": "peat_clump", "aspect_ratio": values["peat_aspect_ratio"]}


EFFECT = ParticleShape()
