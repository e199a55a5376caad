"""Stop signal shared by the diagnosis loops."""


class Stopped(RuntimeError):
    """should_stop() turned true."""
