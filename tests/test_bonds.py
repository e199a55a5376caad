"""Parallel bond (Potyondy & Cundall 2004): increments, stresses and breakage."""
import math

import pytest

from dem.contact.bonds import bond_breaks, bond_force_on_i, bond_geometry, bond_stresses, bond_update

KN, KS = 1e8, 5e7
R = 0.5e-3


def geom():
    return bond_geometry(R, 2 * R, 1.0)


def step(state, v=(0, 0, 0), w=(0, 0, 0), n=(0, 0, 1), dt=1e-6):
    rb, a, i, j = geom()
    return bond_update(*state, *n, *v, *w, dt, KN, KS, a, i, j)


def test_geometry():
    rb, a, i, j = bond_geometry(R, 2 * R, 0.8)
    assert rb == pytest.approx(0.8 * R)
    assert a == pytest.approx(math.pi * rb ** 2)
    assert i == pytest.approx(math.pi * rb ** 4 / 4) and j == pytest.approx(2 * i)


def test_axial_stretch_tension_and_break():
    rb, a, i, j = geom()
    s = (0.0,) * 8
    u = 0.0
    for _ in range(100):                       # i moves away from j along n
        s = step(s, v=(0, 0, 1e-3))
        u += 1e-3 * 1e-6
    fn = s[0]
    assert fn == pytest.approx(KN * a * u, rel=1e-12)
    fx, fy, fz = bond_force_on_i(*s[:4], 0, 0, 1)
    assert fz == pytest.approx(-fn) and fx == fy == 0.0          # pulls i back
    sigma, tau = bond_stresses(fn, 0.0, 0.0, 0.0, rb, a, i, j)
    assert sigma == pytest.approx(KN * u) and tau == 0.0
    sc = 3e4
    assert not bond_breaks(sigma, tau, 1.01 * KN * u, 1e9)
    assert bond_breaks(sigma, tau, 0.99 * KN * u, 1e9)
    assert sc / KN == pytest.approx(3e-4)    # Cui set: breaks after 0.3 mm of pure stretch


def test_shear_and_twist():
    rb, a, i, j = geom()
    s = step((0.0,) * 8, v=(2.0, 0, 0), w=(0, 0, 3.0))
    assert s[1] == pytest.approx(-KS * a * 2e-6)
    assert s[4] == pytest.approx(-KS * j * 3e-6)
    sigma, tau = bond_stresses(s[0], abs(s[1]), s[4], 0.0, rb, a, i, j)
    assert tau == pytest.approx(KS * 2e-6 + KS * 3e-6 * rb)
    assert bond_breaks(sigma, tau, 1e9, 0.99 * tau) and not bond_breaks(sigma, tau, 1e9, 1.01 * tau)


def test_bending_stress():
    rb, a, i, j = geom()
    s = step((0.0,) * 8, w=(4.0, 0, 0))
    assert s[5] == pytest.approx(-KN * i * 4e-6)
    sigma, _ = bond_stresses(0.0, 0.0, 0.0, abs(s[5]), rb, a, i, j)
    assert sigma == pytest.approx(KN * 4e-6 * rb)


def test_shear_force_rotates_with_the_normal():
    s = (0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    c, sn = math.cos(0.3), math.sin(0.3)
    out = step(s, n=(sn, 0.0, c))             # normal tilted in the x-z plane
    fs = out[1:4]
    assert math.sqrt(sum(f * f for f in fs)) == pytest.approx(5.0)
    assert fs[0] * sn + fs[2] * c == pytest.approx(0.0, abs=1e-12)
