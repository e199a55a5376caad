"""EEPA normal law (Thakur et al. 2014, eq. 1-4): each branch against its formula."""
import math

import numpy as np
import pytest

from dem.contact.eepa import (ADHESIVE, LOADING, NO_CONTACT, UNLOADING, eepa_k1_hertz,
                              eepa_min_force, eepa_normal_force, eepa_normal_stiffness,
                              eepa_unloading_stiffness)
from dem.contact.hertz_mindlin import hertz_normal

E_STAR, R_STAR = 1.4e7, 2e-4
K1 = eepa_k1_hertz(E_STAR, R_STAR)
N = 1.5


def force(delta, dp, lam=0.6, f0=-2e-3, k_adh=50.0, chi=1.0, f_min=-math.inf):
    return eepa_normal_force(delta, dp, K1, lam, N, f0, k_adh, chi, f_min)


def test_zero_strength_is_hertz():
    for d in (1e-7, 1e-6, 1e-5):
        f, dp, br = eepa_normal_force(d, 0.0, K1, 0.0, 1.5, 0.0, 0.0, 1.0, -math.inf)
        assert br == LOADING and dp == 0.0
        assert f == pytest.approx(hertz_normal(d, E_STAR, R_STAR)[0], rel=1e-12)
        # unloading from a deeper overlap retraces the loading curve when lambda_p = 0
        f2, _, _ = eepa_normal_force(0.5 * d, dp, K1, 0.0, 1.5, 0.0, 0.0, 1.0, -math.inf)
        assert f2 == pytest.approx(hertz_normal(0.5 * d, E_STAR, R_STAR)[0], rel=1e-12)


def test_no_contact_at_non_positive_overlap():
    assert force(0.0, 1e-6)[0] == 0.0 and force(-1e-6, 1e-6)[2] == NO_CONTACT
    assert force(-1e-6, 3e-6)[1] == 3e-6      # history kept


def test_loading_branch_and_plastic_overlap():
    d = 1e-5
    f, dp, br = force(d, 0.0)
    assert br == LOADING
    assert f == pytest.approx(-2e-3 + K1 * d ** N)
    assert dp == pytest.approx(0.6 ** (1 / N) * d)
    # the unloading line through the loading point: k2 (d^n - dp^n) = k1 d^n
    k2 = eepa_unloading_stiffness(K1, 0.6)
    assert k2 * (d ** N - dp ** N) == pytest.approx(K1 * d ** N)


def test_unloading_branch_passes_f0_at_plastic_overlap():
    d = 1e-5
    _, dp, _ = force(d, 0.0)
    k2 = K1 / 0.4
    for dd in (0.9 * d, 0.7 * d, dp):
        f, dp2, br = force(dd, dp)
        assert br == UNLOADING and dp2 == dp
        assert f == pytest.approx(-2e-3 + k2 * (dd ** N - dp ** N))
    assert force(dp, dp)[0] == pytest.approx(-2e-3, abs=1e-12)
    # reloading stays on the stiffer line until it meets the virgin curve again
    f_re, dp3, br = force(1.2 * d, dp)
    assert br == LOADING and dp3 > dp


def test_adhesive_branch_below_plastic_overlap():
    d = 1e-5
    _, dp, _ = force(d, 0.0)
    small = 0.05 * dp
    f, _, br = force(small, dp)
    assert br == ADHESIVE
    assert f == pytest.approx(-2e-3 - 50.0 * small)
    # continuity where the unloading line meets the adhesive branch (bisection on the switch)
    lo, hi = small, dp
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if force(mid, dp)[2] == ADHESIVE else (lo, mid)
    assert force(lo, dp)[0] == pytest.approx(force(hi, dp)[0], abs=1e-9)


def test_force_floor_and_min_force():
    fmin = eepa_min_force(-2e-3, 3.5, 1e-5)
    assert fmin == pytest.approx(-2e-3 - 1.5 * math.pi * 3.5 * 1e-5)
    d = 1e-5
    _, dp, _ = force(d, 0.0)
    f, _, br = force(0.05 * dp, dp, k_adh=1e3, f_min=fmin)
    assert br == ADHESIVE and f == fmin


def test_cycle_dissipates_energy_with_plasticity():
    """Work of a load-unload cycle is > 0 for lambda_p > 0 and ~0 for lambda_p = 0."""
    def cycle_work(lam):
        up = np.linspace(0, 1e-5, 4001)
        down = up[::-1]
        dp, w = 0.0, 0.0
        for path in (up, down):
            fprev = None
            for i, d in enumerate(path):
                f, dp, _ = eepa_normal_force(d, dp, K1, lam, N, 0.0, 0.0, 1.0, -math.inf)
                if fprev is not None:
                    w += 0.5 * (f + fprev) * (d - path[i - 1])
                fprev = f
        return w
    e_load = K1 * 1e-5 ** 2.5 / 2.5
    assert abs(cycle_work(0.0)) < 1e-3 * e_load
    assert cycle_work(0.6) > 0.5 * e_load


def test_stiffness_matches_finite_difference():
    d = 1e-5
    _, dp, _ = force(d, 0.0)
    for dd in (1.1 * d, 0.8 * d, 0.05 * dp):
        h = 1e-10
        fd = (force(dd + h, dp)[0] - force(dd - h, dp)[0]) / (2 * h)
        assert eepa_normal_stiffness(dd, dp, K1, 0.6, N, 50.0, 1.0) == pytest.approx(fd, rel=1e-4)
