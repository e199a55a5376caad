"""Prescribed wall motion: a piecewise-linear velocity profile in time."""
from __future__ import annotations

import math

import numpy as np
from numba import njit


class VelocityProfile:
    """Velocity v(t) linear between knots (t_k, v_k); constant before the first
    and after the last knot.  The displacement is integrated exactly.

    ``VelocityProfile.steps([(duration_s, (vx, vy, vz)), ...])`` builds the
    usual press-hold-return profile with 1 µs ramps between segments; the wall
    stops after the last segment and is at rest before ``start_s``."""

    def __init__(self, times, velocities):
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        v = np.asarray(velocities, dtype=np.float64).reshape(-1, 3)
        if t.size == 0 or t.size != v.shape[0]:
            raise ValueError("motion: times and velocities must be non-empty and of equal length")
        if np.any(np.diff(t) < 0):
            raise ValueError("motion: times must be non-decreasing")
        self.times, self.velocities = t, v

    @classmethod
    def still(cls):
        return cls([0.0], [(0.0, 0.0, 0.0)])

    @classmethod
    def constant(cls, velocity):
        return cls([0.0], [velocity])

    @classmethod
    def steps(cls, segments, ramp_s: float = 1e-6, start_s: float = 0.0):
        times, vels, t = [], [], start_s
        if start_s > 0:                      # at rest until start_s
            times.append(max(0.0, start_s - ramp_s))
            vels.append((0.0, 0.0, 0.0))
        for duration, vel in segments:
            if duration <= 0 or not math.isfinite(duration):
                raise ValueError(f"motion: segment duration {duration!r} must be > 0")
            times += [t, t + duration - ramp_s]
            vels += [vel, vel]
            t += duration
        times.append(t)
        vels.append((0.0, 0.0, 0.0))
        return cls(times, vels)

    def velocity(self, t: float) -> np.ndarray:
        return np.array([np.interp(t, self.times, self.velocities[:, k]) for k in range(3)])

    def displacement(self, t: float) -> np.ndarray:
        out = np.zeros(3)
        _displacement(self.times, self.velocities, self.times.size, t, out)
        return out


@njit(cache=True)
def _displacement(times, vels, n, t, out):
    """Exact integral of the piecewise-linear velocity from 0 to t (out, 3)."""
    for c in range(3):
        out[c] = 0.0
    if n == 0:
        return
    t_prev = 0.0
    # before the first knot: constant v_0
    for k in range(-1, n):
        if k == -1:
            seg_end = times[0]
        elif k == n - 1:
            seg_end = 1e300
        else:
            seg_end = times[k + 1]
        lo = t_prev
        hi = seg_end if seg_end < t else t
        if hi > lo:
            for c in range(3):
                if k == -1:
                    va = vels[0, c]
                    vb = vels[0, c]
                elif k == n - 1:
                    va = vels[n - 1, c]
                    vb = vels[n - 1, c]
                else:
                    span = times[k + 1] - times[k]
                    sa = (lo - times[k]) / span if span > 0 else 0.0
                    sb = (hi - times[k]) / span if span > 0 else 1.0
                    va = vels[k, c] + sa * (vels[k + 1, c] - vels[k, c])
                    vb = vels[k, c] + sb * (vels[k + 1, c] - vels[k, c])
                out[c] += 0.5 * (va + vb) * (hi - lo)
        if seg_end >= t:
            return
        if seg_end > t_prev:
            t_prev = seg_end


@njit(cache=True)
def _velocity(times, vels, n, t, out):
    if n == 0:
        for c in range(3):
            out[c] = 0.0
        return
    if t <= times[0]:
        for c in range(3):
            out[c] = vels[0, c]
        return
    if t >= times[n - 1]:
        for c in range(3):
            out[c] = vels[n - 1, c]
        return
    k = 0
    while times[k + 1] < t:
        k += 1
    span = times[k + 1] - times[k]
    s = (t - times[k]) / span if span > 0 else 1.0
    for c in range(3):
        out[c] = vels[k, c] + s * (vels[k + 1, c] - vels[k, c])


@njit(cache=True)
def update_walls(motion_t, motion_v, motion_n, t, offset, velocity):
    """Set every wall's translation (from t = 0) and velocity at time t."""
    for w in range(offset.shape[0]):
        _displacement(motion_t[w], motion_v[w], motion_n[w], t, offset[w])
        _velocity(motion_t[w], motion_v[w], motion_n[w], t, velocity[w])
