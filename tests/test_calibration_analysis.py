"""Plackett-Burman main-effect ANOVA and the Box-Behnken quadratic fit on known responses."""
import numpy as np
import pytest
from scipy import stats

from dem.calibration.analysis import (analyze_pb, code_two_level, fit_quadratic,
                                      quadratic_terms, select_significant)
from dem.calibration.designs import box_behnken, plackett_burman
from dem.calibration.factors import reference_factors

NAMES = list("ABCDEFG")
COEF = np.array([0.0, 2.0, -1.5, 0.0, 1.0, 0.0, 4.0])  # y = 30 + X b, effects = 2 b


def _pb_response(noise_sd=0.1, replicates=1, seed=0):
    design = plackett_burman(reference_factors())
    coded = np.repeat(design.coded, replicates, axis=0)
    rng = np.random.default_rng(seed)
    return design, coded, 30.0 + coded @ COEF + rng.normal(0, noise_sd, coded.shape[0])


def test_pb_recovers_effects_and_significant_set():
    design, coded, y = _pb_response()
    result = analyze_pb(coded, y, NAMES)
    for name, b in zip(NAMES, COEF):
        assert result.effects[name] == pytest.approx(2 * b, abs=0.2)
    assert result.df_resid == 4                      # 12 runs - 8 terms: the dummy columns
    assert result.ranking[:4] == ["G", "B", "C", "E"]
    assert sorted(result.significant) == ["B", "C", "E", "G"]
    assert all(result.p_values[n] > 0.1 for n in "ADF")
    assert result.intercept == pytest.approx(30.0, abs=0.1)


def test_pb_effect_is_difference_of_level_means_and_t_by_hand():
    design, coded, y = _pb_response(noise_sd=0.5, seed=3)
    result = analyze_pb(coded, y, NAMES)
    for j, name in enumerate(NAMES):
        high, low = y[coded[:, j] > 0].mean(), y[coded[:, j] < 0].mean()
        assert result.effects[name] == pytest.approx(high - low, rel=1e-10)
    # Residual = the sum of squares of the 4 dummy columns (Plackett & Burman's error estimate).
    dummy_ss = sum((design.dummy_coded[:, d] @ y) ** 2 / 12 for d in range(4))
    assert result.residual_ss == pytest.approx(dummy_ss, rel=1e-9)
    se = np.sqrt(dummy_ss / 4 / 12)
    t_b = result.coefficients["B"] / se
    assert result.t_values["B"] == pytest.approx(t_b, rel=1e-9)
    assert result.p_values["B"] == pytest.approx(2 * stats.t.sf(abs(t_b), 4), rel=1e-9)
    assert sum(result.contributions_pct.values()) <= 100.0 + 1e-9


def test_pb_replicates_averaged_or_pooled():
    _, coded, y = _pb_response(noise_sd=0.3, replicates=3, seed=1)
    averaged = analyze_pb(coded, y, NAMES, average=True)
    pooled = analyze_pb(coded, y, NAMES, average=False)
    assert averaged.n_runs == 12 and averaged.df_resid == 4
    assert pooled.n_runs == 36 and pooled.df_resid == 28
    for name in NAMES:   # same effect estimates, different error
        assert averaged.effects[name] == pytest.approx(pooled.effects[name], rel=1e-9)


def test_top_k_and_threshold_selection():
    _, coded, y = _pb_response()
    result = analyze_pb(coded, y, NAMES, top_k=2)
    assert result.significant == ["G", "B"]
    assert select_significant(result.ranking, result.p_values, p_threshold=1e-12) == []
    with pytest.raises(ValueError, match="top_k"):
        select_significant(result.ranking, result.p_values, top_k=9)
    with pytest.raises(ValueError, match="p_threshold"):
        select_significant(result.ranking, result.p_values, p_threshold=1.5)


def test_pb_bad_inputs():
    design, coded, y = _pb_response()
    with pytest.raises(ValueError, match="too few runs"):
        analyze_pb(coded[:8], y[:8], NAMES)
    with pytest.raises(ValueError, match="coded -1/\\+1"):
        analyze_pb(coded * 0.5, y, NAMES)
    with pytest.raises(ValueError, match="one response per run"):
        analyze_pb(coded, y[:-1], NAMES)
    with pytest.raises(ValueError, match="finite"):
        analyze_pb(coded, np.where(np.arange(12) == 3, np.nan, y), NAMES)
    with pytest.raises(ValueError, match="exactly 2"):
        code_two_level(np.array([0.1, 0.2, 0.3, 0.1]), "A")
    np.testing.assert_array_equal(code_two_level(np.array([0.2, 1.04, 0.2]), "A"), [-1, 1, -1])


def test_bbd_quadratic_recovers_known_surface():
    space = reference_factors().subset("BCEG")
    coded = box_behnken(space).coded
    x1, x2, x3, x4 = coded.T
    truth = {"B": 1.0, "C": -2.0, "E": 0.5, "G": 3.0, "C*G": -1.2, "B*E": 0.4,
             "B^2": 0.8, "G^2": -1.5}
    rng = np.random.default_rng(5)
    y = (33.0 + x1 - 2 * x2 + 0.5 * x3 + 3 * x4 - 1.2 * x2 * x4 + 0.4 * x1 * x3
         + 0.8 * x1 ** 2 - 1.5 * x4 ** 2 + rng.normal(0, 0.05, coded.shape[0]))
    fit = fit_quadratic(coded, y, space.names)
    assert fit.terms == quadratic_terms(space.names) and len(fit.terms) == 14
    assert fit.intercept == pytest.approx(33.0, abs=0.1)
    for term in fit.terms:
        assert fit.coefficients[term] == pytest.approx(truth.get(term, 0.0), abs=0.1), term
    assert fit.r_squared > 0.999 and fit.model_p < 1e-10
    assert fit.df_resid == 29 - 15 and fit.pure_error_df == 4
    assert fit.lack_of_fit_p is not None and fit.lack_of_fit_p > 0.01
    for term in truth:
        assert fit.p_values[term] < 1e-3
    np.testing.assert_allclose(fit.predict(coded), y, atol=0.2)


def test_quadratic_lack_of_fit_detects_missing_curvature():
    space = reference_factors().subset("BCE")
    coded = box_behnken(space, center=5).coded
    rng = np.random.default_rng(2)
    # B^2 * C moves C's slope between the B-C edge runs and the C-E edge runs, which no
    # second-order model can follow; small pure error from the centre points.
    y = 10 + 3 * coded[:, 0] ** 2 * coded[:, 1] + rng.normal(0, 0.01, coded.shape[0])
    fit = fit_quadratic(coded, y, space.names)
    assert fit.lack_of_fit_p < 0.01


def test_quadratic_needs_three_levels_and_enough_runs():
    two_level = plackett_burman(reference_factors().subset("BCEG")).coded
    two_level = np.vstack([two_level, two_level])
    with pytest.raises(ValueError, match="rank deficient"):
        fit_quadratic(two_level, np.arange(two_level.shape[0], dtype=float), list("BCEG"))
    coded = box_behnken(reference_factors().subset("BCE"), center=0).coded
    with pytest.raises(ValueError, match="too few runs"):
        fit_quadratic(coded[:9], np.arange(9.0), list("BCE"))


# ---------------------------------------------------------------- `dibble analyze` / `fit`

def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


def _pb_csv(tmp_path, coded_units=False):
    design, coded, y = _pb_response(noise_sd=0.1, replicates=3, seed=4)
    space = design.space
    values = coded if coded_units else space.decode(coded)
    rows = [[i // 3 + 1, i % 3 + 1, 100 + i] + list(v) + [yy] for i, (v, yy) in enumerate(zip(values, y))]
    return _write(tmp_path / "pb.csv", ["run", "replicate", "seed"] + NAMES + ["angle"], rows), y


@pytest.mark.parametrize("coded_units", [False, True])
def test_analyze_pb_cli_on_real_and_coded_columns(tmp_path, capsys, coded_units):
    import json
    from service.cli import main as dibble

    path, _ = _pb_csv(tmp_path, coded_units)
    assert dibble(["analyze", "pb", "--csv", str(path), "--response", "angle", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"effects", "p_values", "ranking", "significant"}
    assert set(out["effects"]) == set(NAMES)            # run/replicate/seed are not factors
    for name, b in zip(NAMES, COEF):
        assert out["effects"][name] == pytest.approx(2 * b, abs=0.2)
    assert sorted(out["significant"]) == ["B", "C", "E", "G"] and out["df_resid"] == 4
    assert dibble(["analyze", "pb", "--csv", str(path), "--response", "angle",
                   "--factors", "B,G", "--top-k", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["significant"] == ["G"]


def test_analyze_bbd_and_fit_cli(tmp_path, capsys):
    import json
    from service.cli import main as dibble

    space = reference_factors().subset("BCEG").with_ranges(
        {"B": (0.010, 0.046), "C": (0.51, 0.75), "E": (0.020, 0.026), "G": (0.10, 1.46)})
    design = box_behnken(space)
    u = design.coded
    y = 32 + 2 * u[:, 0] - u[:, 1] + 0.5 * u[:, 2] + 3 * u[:, 3] - 1.0 * u[:, 3] ** 2
    path = _write(tmp_path / "bbd.csv", list("BCEG") + ["angle"],
                  [list(r) + [v] for r, v in zip(design.real, y)])
    assert dibble(["analyze", "bbd", "--csv", str(path), "--response", "angle", "--json"]) == 0
    quad = json.loads(capsys.readouterr().out)
    assert quad["coefficients"]["G"] == pytest.approx(3.0, abs=1e-6)
    assert quad["coefficients"]["G^2"] == pytest.approx(-1.0, abs=1e-6)
    assert quad["ranges"]["G"] == pytest.approx([0.10, 1.46])
    assert dibble(["fit", "--csv", str(path), "--response", "angle", "--target", "32.86",
                   "--seed", "2", "--ensemble", "3", "--generations", "30", "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert set(fit) >= {"hidden_neurons", "r2_train", "r2_test", "mse_train", "mse_test",
                        "optimum", "predicted", "prediction_spread", "n_solutions_within_tol"}
    assert fit["predicted"] == pytest.approx(32.86, abs=0.1) and fit["r2_test"] > 0.8
    for name, (lo, hi) in {"B": (0.010, 0.046), "G": (0.10, 1.46)}.items():
        assert lo <= fit["optimum"][name] <= hi
    # The optimum is a true solution of the known surface, not just of the network.
    c = space.encode([[fit["optimum"][n] for n in "BCEG"]])[0]
    truth = 32 + 2 * c[0] - c[1] + 0.5 * c[2] + 3 * c[3] - c[3] ** 2
    assert truth == pytest.approx(32.86, abs=0.5)


@pytest.mark.parametrize("content, argv_extra, message", [
    ("A,B,angle\n1,2,3\n", ["--response", "slope"], "--response 'slope': no such column"),
    ("A,B,angle\n1,x,3\n-1,1,2\n", ["--response", "angle"], "column 'B' line 2: 'x' is not a number"),
    ("A,B,angle\n1,1\n", ["--response", "angle"], "line 2 has 2 fields"),
    ("", ["--response", "angle"], "the file is empty"),
    ("A,B,angle\n", ["--response", "angle"], "no data rows"),
    ("A,B,angle\n1,1,3\n-1,-1,2\n1,-1,2\n", ["--response", "angle"], "too few runs for 2 factors"),
    ("A,B,angle\n1,1,3\n0,1,2\n-1,-1,2\n", ["--response", "angle"], "column 'A' has 3 distinct"),
    ("A,B,angle\n1,1,3\n-1,-1,2\n", ["--response", "angle", "--factors", "A,Z"], "--factors: column(s) Z"),
    ("A,B,angle\n1,1,nan\n-1,-1,2\n", ["--response", "angle"], "non-finite"),
])
def test_bad_csvs_give_one_line_errors(tmp_path, capsys, content, argv_extra, message):
    from service.cli import main as dibble

    path = tmp_path / "bad.csv"
    path.write_text(content)
    assert dibble(["analyze", "pb", "--csv", str(path)] + argv_extra) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_fit_and_bbd_cli_reject_too_few_rows(tmp_path, capsys):
    from service.cli import main as dibble

    path = _write(tmp_path / "few.csv", ["B", "C", "E", "angle"],
                  [[0, 0, 0, 1], [1, 0, 0, 2], [0, 1, 0, 3], [0, 0, 1, 4]])
    assert dibble(["fit", "--csv", str(path), "--response", "angle", "--target", "3"]) == 2
    assert "too few" in capsys.readouterr().err
    assert dibble(["analyze", "bbd", "--csv", str(path), "--response", "angle"]) == 2
    assert "too few runs for a quadratic model" in capsys.readouterr().err
    assert dibble(["analyze", "pb", "--csv", str(tmp_path / "none.csv"), "--response", "y"]) == 2
