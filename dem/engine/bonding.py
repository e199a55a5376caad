"""Parallel bonds in the engine: which pairs are bonded, and the bond force pass.

The law of one bond is :mod:`dem.contact.bonds` (Potyondy & Cundall 2004, parallel bond).
A bond is formed between two particles that touch (or are within ``gap``) when
:meth:`dem.engine.simulation.Simulation.form_bonds` is called; it acts in parallel with the
contact law of the pair, carries no load when formed, and breaks for good when its normal or
shear stress reaches the critical value.  Bonds live in their own list (not the neighbour list),
so a bonded pair stays bonded however far it is pulled until the bond breaks.

:func:`bond_forces` is one serial pass over the intact bonds; it adds into the force and torque
buffers of chunk 0 after the contact pass (flagging the rows' blocks), so results stay
bit-reproducible for a thread count.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..contact.bonds import bond_breaks, bond_force_on_i, bond_geometry, bond_stresses, bond_update
from .kernel import BLOCK_SHIFT, apply_pair, contact_point_velocity

#: bond state row: normal force, shear force (3), twisting moment, bending moment (3)
B_FN, B_FSX, B_FSY, B_FSZ, B_MN, B_MSX, B_MSY, B_MSZ = range(8)
BOND_STATE = 8


@dataclass(frozen=True)
class ParallelBondLaw:
    """Parameters of the parallel bonds (SI): stiffness per area kn, ks [N/m3], critical normal
    and shear stresses [Pa], bond radius Rb = ``radius_multiplier`` x min(R1, R2)."""

    normal_stiffness: float
    shear_stiffness: float
    critical_normal_stress: float
    critical_shear_stress: float
    radius_multiplier: float = 1.0

    def __post_init__(self):
        for name, hi in (("normal_stiffness", 1e16), ("shear_stiffness", 1e16),
                         ("critical_normal_stress", 1e12), ("critical_shear_stress", 1e12),
                         ("radius_multiplier", 10.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v <= hi):
                raise ValueError(f"bonds.{name} = {v!r} is outside the allowed range (0, {hi:g}]")

    def as_array(self) -> np.ndarray:
        return np.array([self.normal_stiffness, self.shear_stiffness, self.critical_normal_stress,
                         self.critical_shear_stress, self.radius_multiplier])


@njit(cache=True)
def touching_pairs(pos, radius, nl_start, nl_nbr, gap):
    """(i, j) of the neighbour-list pairs with surface distance <= gap."""
    n = nl_start.shape[0] - 1
    out_i = np.empty(nl_nbr.shape[0], dtype=np.int64)
    out_j = np.empty(nl_nbr.shape[0], dtype=np.int64)
    m = 0
    for i in range(n):
        for k in range(nl_start[i], nl_start[i + 1]):
            j = nl_nbr[k]
            dx = pos[i, 0] - pos[j, 0]
            dy = pos[i, 1] - pos[j, 1]
            dz = pos[i, 2] - pos[j, 2]
            if math.sqrt(dx * dx + dy * dy + dz * dz) <= radius[i] + radius[j] + gap:
                out_i[m] = i
                out_j[m] = j
                m += 1
    return out_i[:m], out_j[:m]


@njit(cache=True)
def bond_forces(pos, vel, omega, radius, bond_i, bond_j, state, intact, law, dt, F, TQ, dirty):
    """Advance every intact bond by dt, break the overloaded ones, add the forces and moments of
    the others to F and TQ (a per-thread buffer: the blocks of the rows written are flagged in
    ``dirty``, see :mod:`dem.engine.kernel`).  Returns the number of bonds that broke."""
    kn, ks, sigma_c, tau_c, lam = law[0], law[1], law[2], law[3], law[4]
    broke = 0
    for b in range(bond_i.shape[0]):
        if intact[b] == 0:
            continue
        i = bond_i[b]
        j = bond_j[b]
        dx = pos[i, 0] - pos[j, 0]
        dy = pos[i, 1] - pos[j, 1]
        dz = pos[i, 2] - pos[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        nx = dx / d
        ny = dy / d
        nz = dz / d
        ri = radius[i]
        rj = radius[j]
        delta = ri + rj - d
        cri = ri - 0.5 * delta           # lever arms to the bond's centre plane
        crj = rj - 0.5 * delta
        vx, vy, vz = contact_point_velocity(i, j, nx, ny, nz, cri, crj, vel, omega)
        rb, area, inertia, polar = bond_geometry(ri, rj, lam)
        fn, fsx, fsy, fsz, mn, msx, msy, msz = bond_update(
            state[b, B_FN], state[b, B_FSX], state[b, B_FSY], state[b, B_FSZ], state[b, B_MN],
            state[b, B_MSX], state[b, B_MSY], state[b, B_MSZ], nx, ny, nz, vx, vy, vz,
            omega[i, 0] - omega[j, 0], omega[i, 1] - omega[j, 1], omega[i, 2] - omega[j, 2], dt,
            kn, ks, area, inertia, polar)
        sigma, tau = bond_stresses(fn, math.sqrt(fsx * fsx + fsy * fsy + fsz * fsz), mn,
                                   math.sqrt(msx * msx + msy * msy + msz * msz), rb, area, inertia, polar)
        if bond_breaks(sigma, tau, sigma_c, tau_c):
            intact[b] = 0
            for c in range(BOND_STATE):
                state[b, c] = 0.0
            broke += 1
            continue
        state[b, B_FN] = fn
        state[b, B_FSX] = fsx
        state[b, B_FSY] = fsy
        state[b, B_FSZ] = fsz
        state[b, B_MN] = mn
        state[b, B_MSX] = msx
        state[b, B_MSY] = msy
        state[b, B_MSZ] = msz
        fx, fy, fz = bond_force_on_i(fn, fsx, fsy, fsz, nx, ny, nz)
        dirty[i >> BLOCK_SHIFT] = 1
        dirty[j >> BLOCK_SHIFT] = 1
        # shear force at the bond plane, moments +M on i and -M on j
        mx = mn * nx + msx
        my = mn * ny + msy
        mz = mn * nz + msz
        apply_pair(i, j, fx, fy, fz, fsx, fsy, fsz, mx, my, mz, -mx, -my, -mz, nx, ny, nz, cri, crj, F, TQ)
    return broke
