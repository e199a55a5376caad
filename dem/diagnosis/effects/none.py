"""The baseline model itself: the gap is noise or measurement error."""
from . import Effect


class NoEffect(Effect):
    name = "none"
    description = "the calibrated baseline model unchanged (the gap is noise or measurement)"
    signature = "no systematic change"
    parameters = ()

    def _modify(self, opts, values):
        pass


EFFECT = NoEffect()
