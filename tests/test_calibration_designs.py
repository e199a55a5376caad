"""Designs of the calibration: factor coding, Plackett-Burman, steepest ascent, Box-Behnken."""
import itertools

import numpy as np
import pytest

from dem.calibration.designs import (box_behnken, derive_seed, plackett_burman, replicate_runs,
                                     select_next_range, steepest_ascent)
from dem.calibration.factors import Factor, FactorSpace, parse_factor_spec, reference_factors


# ---------------------------------------------------------------- factors

def test_reference_factors_are_table_1_with_interaction_entries():
    space = reference_factors()
    assert space.names == list("ABCDEFG")
    assert space["A"].low == 0.20 and space["A"].high == 1.04
    assert space["E"].low == 0.020 and space["E"].high == 0.035
    assert space["G"].low == 0.1 and space["G"].high == 3.5 and space["G"].unit == "J/m2"
    assert space["A"].entry == "particle-particle.sliding_friction"
    assert space["B"].entry == "particle-particle.rolling_friction"
    assert space["C"].entry == "particle-particle.restitution"
    assert space["D"].entry == "particle-wall.sliding_friction"
    assert space["E"].entry == "particle-wall.rolling_friction"
    assert space["F"].entry == "particle-wall.restitution"
    assert space["G"].entry == "particle-particle.surface_energy"
    # Non-significant factors are held at these midpoints in the reference.
    mid = space.midpoints
    assert mid["A"] == pytest.approx(0.62) and mid["D"] == pytest.approx(0.25)
    assert mid["F"] == pytest.approx(0.16)


def test_coding_round_trip_and_levels():
    space = reference_factors()
    real = np.vstack([space.lows, space.highs, (space.lows + space.highs) / 2])
    coded = space.encode(real)
    np.testing.assert_allclose(coded, [[-1] * 7, [1] * 7, [0] * 7], atol=1e-12)
    np.testing.assert_allclose(space.decode(coded), real, rtol=1e-12)
    assert space["G"].encode(1.8) == pytest.approx(0.0)
    assert space["G"].decode(0.5) == pytest.approx(1.8 + 0.5 * 1.7)


def test_factor_validation_messages():
    with pytest.raises(ValueError, match="low must be less than high"):
        Factor("X", 1.0, 1.0)
    with pytest.raises(ValueError, match="physical bound"):
        Factor("C", 0.5, 1.2, upper_bound=1.0)
    with pytest.raises(ValueError, match="unique"):
        FactorSpace((Factor("X", 0, 1), Factor("X", 0, 2)))


def test_parse_factor_spec():
    factor, direction = parse_factor_spec("B=0.01:0.05:+")
    assert (factor.low, factor.high, direction) == (0.01, 0.05, 1)
    assert factor.entry == "particle-particle.rolling_friction"  # keeps the reference mapping
    factor, direction = parse_factor_spec("porosity=0.3:0.5")
    assert factor.name == "porosity" and direction is None and factor.entry == ""
    assert parse_factor_spec("C=0.2:0.6:-")[1] == -1
    for bad in ("B", "B=0.1", "B=a:b", "B=0.1:0.2:x", "B=0.2:0.1", "C=0.5:1.5"):
        with pytest.raises(ValueError):
            parse_factor_spec(bad)


# ---------------------------------------------------------------- Plackett-Burman

def test_pb_12_runs_7_factors_4_dummies_orthogonal():
    design = plackett_burman(reference_factors())
    assert design.coded.shape == (12, 7)
    assert design.dummy_coded.shape == (12, 4)
    full = np.hstack([design.coded, design.dummy_coded])
    assert set(np.unique(full)) == {-1.0, 1.0}
    # Every column is balanced (6 high, 6 low) and all 11 columns are mutually orthogonal.
    np.testing.assert_array_equal(full.sum(axis=0), np.zeros(11))
    np.testing.assert_array_equal(full.T @ full, 12 * np.eye(11))
    assert len(np.unique(full, axis=0)) == 12
    # Real values are exactly the Table 1 levels.
    real = design.real
    for j, factor in enumerate(design.space):
        assert set(np.round(real[:, j], 12)) == {round(factor.low, 12), round(factor.high, 12)}


def test_pb_12_matches_the_published_table():
    # Plackett & Burman (1946), N = 12: the first row is the generator below, each next row is
    # the previous one shifted right by one column, and the last row is all minus.
    generator = np.array([1 if c == "+" else -1 for c in "++-+++---+-"])
    published = np.vstack([np.roll(generator, i) for i in range(11)] + [-np.ones(11)])
    design = plackett_burman(reference_factors())
    np.testing.assert_array_equal(np.hstack([design.coded, design.dummy_coded]), published)


def test_pb_sizes_follow_factor_count():
    three = FactorSpace(tuple(Factor(n, 0, 1) for n in "XYZ"))
    assert plackett_burman(three).coded.shape == (8, 3)     # 4 runs would leave no dummy
    eleven = FactorSpace(tuple(Factor(f"x{i}", 0, 1) for i in range(11)))
    d = plackett_burman(eleven)
    assert d.coded.shape == (16, 11) and d.dummy_coded.shape == (16, 4)
    with pytest.raises(ValueError, match="multiple of 4"):
        plackett_burman(reference_factors(), n_runs=10)
    with pytest.raises(ValueError, match="no 28-run Plackett-Burman design: n_runs must be 2\\^a"):
        plackett_burman(reference_factors(), n_runs=28)


@pytest.mark.parametrize("n_runs, generator", [
    (8, "+++-+--"), (16, "++++-+-++--+---"), (20, "++--++++-+-+----++-")])
def test_pb_8_16_20_match_the_published_tables(n_runs, generator):
    # Plackett & Burman (1946), built like N = 12: the generator row, its right shifts, then a
    # row of all minus. pyDOE3 builds 20 runs with the signs flipped and the rows rotated, and
    # 8 and 16 as Sylvester designs; a relabelling (rows, columns, signs) gives the tables.
    row = np.array([1 if c == "+" else -1 for c in generator])
    published = np.vstack([np.roll(row, i) for i in range(n_runs - 1)] + [-np.ones(n_runs - 1)])
    space = FactorSpace(tuple(Factor(f"x{i}", 0, 1) for i in range(3)))
    design = plackett_burman(space, n_runs=n_runs)
    np.testing.assert_array_equal(np.hstack([design.coded, design.dummy_coded]), published)


def test_pb_24_is_pyDOE3s_orthogonal_design():
    # pyDOE3's 24 runs are its 12-run design doubled, not the published cyclic one: kept as is
    import pyDOE3

    space = FactorSpace(tuple(Factor(f"x{i}", 0, 1) for i in range(20)))
    design = plackett_burman(space)
    full = np.hstack([design.coded, design.dummy_coded])
    np.testing.assert_array_equal(full, pyDOE3.pbdesign(23))
    np.testing.assert_array_equal(full.T @ full, 24 * np.eye(23))


def test_replicates_have_distinct_reproducible_seeds():
    design = plackett_burman(reference_factors())
    rows = replicate_runs(design, 3, base_seed=7, stage_key=1)
    assert len(rows) == 36
    assert len({r["seed"] for r in rows}) == 36
    assert rows == replicate_runs(design, 3, base_seed=7, stage_key=1)
    assert rows[0]["seed"] != replicate_runs(design, 3, base_seed=8, stage_key=1)[0]["seed"]
    assert [r["replicate"] for r in rows[:3]] == [0, 1, 2]
    assert rows[3]["factors"] == design.run_factors()[1]
    assert derive_seed(1, 2, 3) == derive_seed(1, 2, 3) != derive_seed(1, 2, 4)
    with pytest.raises(ValueError):
        replicate_runs(design, 0)


# ---------------------------------------------------------------- steepest ascent

def _paper_path():
    space = reference_factors().subset("BCEG")
    return steepest_ascent(space, 6, "equal-steps", directions={"B": 1, "C": -1, "E": 1, "G": 1})


def test_equal_steps_levels_by_hand():
    path = _paper_path()
    real = path.real
    # (0.10 - 0.01) / 5 = 0.018 per step for B; C runs downward in steps of 0.12.
    np.testing.assert_allclose(real[:, 0], [0.010, 0.028, 0.046, 0.064, 0.082, 0.100], atol=1e-12)
    np.testing.assert_allclose(real[:, 1], [0.75, 0.63, 0.51, 0.39, 0.27, 0.15], atol=1e-12)
    np.testing.assert_allclose(real[:, 2], [0.020, 0.023, 0.026, 0.029, 0.032, 0.035], atol=1e-12)
    np.testing.assert_allclose(real[:, 3], [0.10, 0.78, 1.46, 2.14, 2.82, 3.50], atol=1e-12)
    assert path.steps_real["C"] == pytest.approx(-0.12)


def test_next_range_reproduces_the_reference_bbd_box():
    # Level 2 (index 1) nearest to 32.86 deg: the reference's Box-Behnken ranges follow.
    nxt = select_next_range(_paper_path(), [26.0, 32.5, 35.1, 38.0, 41.0, 44.0], 32.86)
    assert nxt.best_index == 1 and nxt.window == (0, 1, 2) and not nxt.at_edge
    expected = {"B": (0.010, 0.046), "C": (0.51, 0.75), "E": (0.020, 0.026), "G": (0.10, 1.46)}
    for name, (lo, hi) in expected.items():
        assert nxt.ranges[name] == pytest.approx((lo, hi), abs=1e-12)


def test_next_range_at_the_ends_of_the_path():
    path = _paper_path()
    first = select_next_range(path, [33.0, 36, 38, 40, 42, 44], 32.86)
    assert first.best_index == 0 and first.window == (0, 1, 2) and first.at_edge
    last = select_next_range(path, [20, 21, 22, 23, 24, 25], 32.86)
    assert last.best_index == 5 and last.window == (3, 4, 5) and last.at_edge
    assert last.ranges["C"] == pytest.approx((0.15, 0.39))
    with pytest.raises(ValueError, match="one response per level"):
        select_next_range(path, [1, 2, 3], 32.86)


def test_gradient_mode_reproduces_montgomerys_steepest_ascent_table():
    # Montgomery, Design and Analysis of Experiments, Example 11.1 (Table 11.3): fitted
    # y = 40.34 + 0.775 x1 + 0.325 x2, reaction time 35 +- 5 min, temperature 155 +- 5 F;
    # step 1 coded unit (5 min) in time, 0.325 / 0.775 = 0.42 (about 2 F) in temperature:
    # 35/155, 40/157, 45/159, 50/161, 55/163, 60/165 (the table rounds to whole degrees).
    space = FactorSpace((Factor("time", 30.0, 40.0), Factor("temp", 150.0, 160.0)))
    path = steepest_ascent(space, 6, "gradient", coefficients={"time": 0.775, "temp": 0.325},
                           start=0.0, key_step=1.0)
    np.testing.assert_allclose(path.real[:, 0], [35, 40, 45, 50, 55, 60])
    np.testing.assert_allclose(path.real[:, 1], [155, 157, 159, 161, 163, 165], atol=0.5)
    assert path.coded[1, 1] == pytest.approx(0.325 / 0.775)


def test_gradient_mode_steps_proportional_to_coefficients():
    space = FactorSpace((Factor("x1", 0.0, 10.0), Factor("x2", 100.0, 200.0)))
    # Key factor x2 (|b| = 4) spans -1..+1; x1 moves b1/b2 = -0.5 as far.
    path = steepest_ascent(space, 5, "gradient", coefficients={"x1": -2.0, "x2": 4.0})
    np.testing.assert_allclose(path.coded[:, 1], [-1, -0.5, 0, 0.5, 1])
    np.testing.assert_allclose(path.coded[:, 0], [0.5, 0.25, 0, -0.25, -0.5])
    np.testing.assert_allclose(path.real[:, 0], [7.5, 6.25, 5.0, 3.75, 2.5])
    assert path.directions == {"x1": -1, "x2": 1}
    # Montgomery's classic path: from the centre, one coded unit of the key factor per step.
    classic = steepest_ascent(space, 4, "gradient", coefficients={"x1": -2.0, "x2": 4.0},
                              start=0.0, key_step=1.0)
    np.testing.assert_allclose(classic.real[:, 1], [150, 200, 250, 300])
    np.testing.assert_allclose(classic.real[:, 0], [5.0, 2.5, 0.0, -2.5])


def test_steepest_errors():
    space = reference_factors().subset("BC")
    with pytest.raises(ValueError, match="needs a direction"):
        steepest_ascent(space, 6, "equal-steps", directions={"B": 1})
    with pytest.raises(ValueError, match="mode must be"):
        steepest_ascent(space, 6, "random", directions={"B": 1, "C": 1})
    with pytest.raises(ValueError, match="levels must be >= 3"):
        steepest_ascent(space, 2, "equal-steps", directions={"B": 1, "C": 1})
    # Restitution beyond 1 on an extrapolating path is refused.
    with pytest.raises(ValueError, match="physical bound"):
        steepest_ascent(space, 6, "gradient", coefficients={"B": 0.1, "C": 1.0},
                        start=0.0, key_step=1.0)
    # Directions default to the sign of the effects.
    path = steepest_ascent(space, 6, "equal-steps", coefficients={"B": 0.3, "C": -0.2})
    assert path.real[0, 1] == pytest.approx(0.75) and path.real[-1, 0] == pytest.approx(0.10)


# ---------------------------------------------------------------- Box-Behnken

def test_bbd_4_factors_29_runs():
    space = reference_factors().subset("BCEG").with_ranges(
        {"B": (0.010, 0.046), "C": (0.51, 0.75), "E": (0.020, 0.026), "G": (0.10, 1.46)})
    design = box_behnken(space)
    assert design.coded.shape == (29, 4)
    nonzero = np.count_nonzero(design.coded, axis=1)
    assert np.sum(nonzero == 0) == 5
    edge = design.coded[nonzero > 0]
    assert edge.shape[0] == 24 and np.all(np.count_nonzero(edge, axis=1) == 2)
    # Each pair of factors is run at its four (+-1, +-1) combinations exactly once.
    for i, j in itertools.combinations(range(4), 2):
        rows = edge[(edge[:, i] != 0) & (edge[:, j] != 0)][:, [i, j]]
        assert sorted(map(tuple, rows)) == [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    real = design.real
    np.testing.assert_allclose(np.unique(np.round(real[:, 3], 12)), [0.10, 0.78, 1.46])
    assert box_behnken(reference_factors().subset("ABC"), center=0).n_runs == 12
    assert box_behnken(reference_factors().subset("ABC"), center=3).n_runs == 15
    with pytest.raises(ValueError, match="at least 3 factors"):
        box_behnken(reference_factors().subset("AB"))


@pytest.mark.parametrize("k, edge_runs", [(6, 48), (7, 56)])
def test_bbd_6_and_7_factors_are_the_published_designs(k, edge_runs):
    """Box & Behnken (1960) designs 6 and 7: blocks of three factors run as 2^3 factorials,
    48 and 56 runs + centre points (54 and 62 with six centre points, as tabulated)."""
    from dem.calibration.analysis import fit_quadratic

    space = reference_factors().subset("ABCDEFG"[:k])
    design = box_behnken(space, center=6)
    assert design.n_runs == edge_runs + 6
    coded = design.coded
    nonzero = np.count_nonzero(coded, axis=1)
    assert np.sum(nonzero == 0) == 6 and np.all(nonzero[nonzero > 0] == 3)
    edge = coded[nonzero > 0]
    assert len({tuple(r) for r in edge}) == edge_runs  # no run twice
    np.testing.assert_array_equal(edge.sum(axis=0), 0)
    # each factor varies in three blocks (12 runs at +1, 12 at -1); every pair varies together
    for i in range(k):
        assert np.sum(edge[:, i] == 1) == np.sum(edge[:, i] == -1) == 12
    shared = {(i, j): int(np.sum((edge[:, i] != 0) & (edge[:, j] != 0)) // 8)
              for i, j in itertools.combinations(range(k), 2)}
    if k == 7:
        assert set(shared.values()) == {1}            # a balanced incomplete block design
    else:
        assert sorted(p for p, n in shared.items() if n == 2) == [(0, 3), (1, 4), (2, 5)]
        assert min(shared.values()) == 1
    # the full quadratic model is estimable: a known surface is recovered exactly
    rng = np.random.default_rng(k)
    n_terms = 1 + 2 * k + k * (k - 1) // 2
    truth = rng.normal(size=n_terms)
    from dem.calibration.analysis import quadratic_matrix
    y = truth[0] + quadratic_matrix(coded, k) @ truth[1:]
    fit = fit_quadratic(coded, y + rng.normal(0, 1e-6, size=len(y)), list(space.names))
    np.testing.assert_allclose(fit.params, truth, atol=1e-4)


# ---------------------------------------------------------------- `dibble design`

def _read_csv(path):
    import csv
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return rows


def test_design_cli_writes_real_units(tmp_path, capsys):
    from service.cli import main as dibble

    out = tmp_path / "pb.csv"
    assert dibble(["design", "pb", "--replicates", "2", "--out", str(out)]) == 0
    rows = _read_csv(out)
    assert len(rows) == 24 and list(rows[0]) == ["run", "replicate", "seed"] + list("ABCDEFG")
    assert {float(r["G"]) for r in rows} == {0.1, 3.5}
    assert len({r["seed"] for r in rows}) == 24

    out = tmp_path / "bbd.csv"
    assert dibble(["design", "bbd", "--factor", "B=0.01:0.046", "--factor", "C=0.51:0.75",
                   "--factor", "E=0.02:0.026", "--factor", "G=0.1:1.46", "--center", "5",
                   "--out", str(out)]) == 0
    rows = _read_csv(out)
    assert len(rows) == 29 and sorted({float(r["G"]) for r in rows}) == [0.1, 0.78, 1.46]

    out = tmp_path / "steep.csv"
    assert dibble(["design", "steepest", "--factor", "B=0.01:0.10:+", "--factor", "C=0.15:0.75:-",
                   "--levels", "6", "--out", str(out)]) == 0
    rows = _read_csv(out)
    assert [float(r["B"]) for r in rows] == pytest.approx([0.01, 0.028, 0.046, 0.064, 0.082, 0.1])
    assert [float(r["C"]) for r in rows] == pytest.approx([0.75, 0.63, 0.51, 0.39, 0.27, 0.15])

    assert dibble(["design", "steepest", "--mode", "gradient", "--factor", "B=0.01:0.1",
                   "--factor", "G=0.1:3.5", "--effect", "B=1", "--effect", "G=-2",
                   "--levels", "3"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == "level,B,G"
    # G is the key factor moving downward over its range; B moves a quarter of its range.
    assert [float(x) for x in lines[1].split(",")[1:]] == pytest.approx([0.0325, 3.5])
    assert [float(x) for x in lines[3].split(",")[1:]] == pytest.approx([0.0775, 0.1])


@pytest.mark.parametrize("argv, message", [
    (["design", "steepest", "--levels", "2"], "levels must be >= 3"),
    (["design", "steepest", "--factor", "B=0.01:0.1"], "needs a direction"),
    (["design", "bbd", "--factor", "B=0.01:0.05", "--factor", "C=0.2:0.4"], "at least 3 factors"),
    (["design", "pb", "--factor", "C=0.5:1.5"], "physical bound"),
    (["design", "pb", "--factor", "B=0.1:0.01"], "low must be less than high"),
    (["design", "bbd", "--factor", "B=0.01:0.05", "--factor", "C=0.2:0.4", "--factor",
      "E=0.02:0.03", "--center", "-1"], "center must be >= 0"),
])
def test_design_cli_errors_are_one_line(argv, message, capsys):
    from service.cli import main as dibble

    assert dibble(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_next_range_skips_levels_without_a_response():
    from dem.calibration.designs import select_next_range, steepest_ascent
    space = FactorSpace((Factor("G", 0.1, 3.5), Factor("B", 0.01, 0.1)))
    path = steepest_ascent(space, n_levels=6, mode="equal-steps", directions={"G": 1, "B": 1})
    y = [10.0, 20.0, 30.0, np.nan, np.nan, np.nan]
    nxt = select_next_range(path, y, 32.86)
    assert nxt.best_index == 2 and nxt.window == (1, 2, 3)
    with pytest.raises(ValueError, match="at least one"):
        select_next_range(path, [np.nan] * 6, 32.86)
    with pytest.raises(ValueError, match="finite"):
        select_next_range(path, [10.0, np.inf, 30.0, 1.0, 2.0, 3.0], 32.86)


def test_path_moved_away_is_montgomerys_stopping_rule_read_for_a_target():
    from dem.calibration.designs import path_moved_away
    nan = float("nan")
    # the reference's path: level 2 nearest, then 35.1 and 38.0 farther and farther
    y = [26.0, 32.5, 35.1, 38.0, 41.0, 44.0]
    assert not path_moved_away(y[:3], 32.86, 2)
    assert path_moved_away(y[:4], 32.86, 2)
    assert path_moved_away(y[:3], 32.86, 1)
    assert not path_moved_away(y, 32.86, 0)  # 0: every level
    # levels not finished yet end what is known, whatever comes after them
    assert not path_moved_away([26.0, 32.5, nan, 38.0, 41.0, nan], 32.86, 2)
    # a response that comes back towards the target within the patience does not stop the path
    assert not path_moved_away([1.3, 85.0, 60.0], 32.86, 2)
    assert path_moved_away([1.3, 85.0, 89.0], 32.86, 2)
    # still approaching the target: never stop
    assert not path_moved_away([10.0, 20.0, 25.0, 30.0], 32.86, 1)
    assert not path_moved_away([nan, 1.0, 2.0], 32.86, 1)
    with pytest.raises(ValueError, match="patience"):
        path_moved_away(y, 32.86, -1)
