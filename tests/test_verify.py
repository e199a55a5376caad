"""The verification suite (dem.verify, `dibble verify --json`): every row passes,
and a deliberately broken setting makes rows fail."""
from __future__ import annotations

import json

import pytest

from dem import verify


@pytest.fixture(scope="module")
def rows():
    return verify.run_verification()


def test_every_row_passes(rows):
    keys = {"test", "quantity", "expected", "got", "rel_error", "tolerance", "pass"}
    assert all(set(r) == keys for r in rows)
    failed = [f"{r['test']} / {r['quantity']}: expected {r['expected']:.6g}, got {r['got']:.6g} "
              f"(rel {r['rel_error']:.2e} > {r['tolerance']:.1e})" for r in rows if not r["pass"]]
    assert not failed, "\n".join(failed)
    tests = {r["test"].split(":")[0] for r in rows}
    for k in range(1, 9):
        assert f"C&O {k}" in tests
    assert {"JKR pull-off and break", "CDT rolling friction", "clump mass and inertia",
            "energy conservation", "EEPA plastic impact", "parallel bond stretch and break"} <= tests


def test_main_json_prints_one_array_and_exit_code(rows, monkeypatch, capsys):
    monkeypatch.setattr(verify, "run_verification", lambda: rows)
    assert verify.main_json() == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == rows
    broken = [dict(rows[0], got=rows[0]["expected"] * 1.5, rel_error=0.5, **{"pass": False})] + rows[1:]
    monkeypatch.setattr(verify, "run_verification", lambda: broken)
    assert verify.main_json() == 1


def test_perturbed_restitution_fails():
    """The engine run with e_engine = 0.9 e must fail the 'restitution in = out' rows."""
    out: list[dict] = []
    verify._test3(out, restitutions=(0.5, 0.8), engine_restitution=lambda e: 0.9 * e)
    assert len(out) == 4 and not any(r["pass"] for r in out)
    assert all(r["rel_error"] > 0.05 for r in out)


def test_wrong_expected_value_fails():
    ok = verify._row("t", "q", 1.0, 1.005, 1e-2)
    bad = verify._row("t", "q", 1.03, 1.005, 1e-2)
    assert ok["pass"] and not bad["pass"]
    assert not verify._row("t", "q", 1.0, float("nan"), 1e-2)["pass"]


def test_reference_solution_limits():
    """The sticking-regime reference reduces to rigid-body Coulomb when sliding throughout."""
    m = verify.AL_OXIDE
    r = 0.0025
    mass = m.density * 4 / 3 * 3.141592653589793 * r ** 3
    wall = verify._rigid(m)
    e_star, g_star = verify.effective_youngs(m, wall), verify.effective_shear(m, wall)
    vn, mu = 1.0, 0.1
    vt, wr = verify.oblique_reference(vn, 1.0, 0.0, r, mass, 0.4 * mass * r * r, e_star, g_star, mu)
    assert vt == pytest.approx(1.0 - 2 * mu * vn, rel=1e-6)
    assert wr == pytest.approx(5.0 * mu * vn, rel=5e-3)       # lever arm R - delta
