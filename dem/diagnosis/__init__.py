"""Sim-to-real gap diagnosis of the pressing test (where the gap lies, which unmodelled effect
causes it, how far it shrinks), candidate effects, twin experiments and their blind validation.

Entry points: :func:`dem.diagnosis.diagnose.diagnose`, :func:`dem.diagnosis.twin.make_twin`,
:func:`dem.diagnosis.twin.validate` and the ``dibble diagnose`` commands
(:mod:`dem.diagnosis.commands`).  See docs/diagnosis.md.
"""
from __future__ import annotations

__all__ = ["diagnose", "make_twin", "validate", "list_effects", "get_effect"]


def diagnose(*a, **kw):
    from .diagnose import diagnose as _d
    return _d(*a, **kw)


def make_twin(*a, **kw):
    from .twin import make_twin as _m
    return _m(*a, **kw)


def validate(*a, **kw):
    from .twin import validate as _v
    return _v(*a, **kw)


def list_effects():
    from .effects import list_effects as _l
    return _l()


def get_effect(name):
    from .effects import get_effect as _g
    return _g(name)
