"""MLP surrogate (hidden size by CV on the training set, 7:3 split, ensemble) and the GA."""
import numpy as np
import pytest
from sklearn.base import clone

from dem.calibration.designs import box_behnken
from dem.calibration.factors import reference_factors
from dem.calibration.genetic import distinct_solutions, optimise_to_target
from dem.calibration.surrogate import (MLPEnsemble, MLPSurrogate, fit_surrogate,
                                       hidden_size_candidates)

BOX = {"B": (0.010, 0.046), "C": (0.51, 0.75), "E": (0.020, 0.026), "G": (0.10, 1.46)}


def _bbd_data(noise_sd=0.0, seed=0, center=5):
    space = reference_factors().subset("BCEG").with_ranges(BOX)
    design = box_behnken(space, center=center)
    u = design.coded
    rng = np.random.default_rng(seed)
    y = (32 + 2 * u[:, 0] - u[:, 1] + 0.5 * u[:, 2] + 3 * u[:, 3] - 1.0 * u[:, 3] ** 2
         + 0.6 * u[:, 0] * u[:, 3] + rng.normal(0, noise_sd, u.shape[0]))
    return space, design.real, y


def test_hidden_size_rule():
    # round(sqrt(4 + 1)) = 2, plus c = 1..11
    assert hidden_size_candidates(4, 1) == list(range(3, 14))
    assert hidden_size_candidates(7, 1) == list(range(4, 15))   # sqrt(8) = 2.83 -> 3


def test_surrogate_fits_a_known_surface_and_reports_metrics():
    space, X, y = _bbd_data(noise_sd=0.05)
    report = fit_surrogate(X, y, seed=3, n_members=3, input_bounds=space.bounds,
                           hidden_candidates=[4, 8, 12], cv_folds=3)
    assert report.train_index.size == 20 and report.test_index.size == 9
    assert set(report.train_index).isdisjoint(report.test_index)
    assert sorted(np.r_[report.train_index, report.test_index]) == list(range(29))
    assert report.hidden_neurons in (4, 8, 12)
    assert report.hidden_neurons == min(report.cv_mse, key=report.cv_mse.get)
    assert report.r2_train > 0.99
    assert report.r2_test > 0.8 and report.ensemble_r2_test > 0.8
    assert report.mse_test == pytest.approx(
        np.mean((report.model.predict(X[report.test_index]) - y[report.test_index]) ** 2))
    # Inputs of very different magnitude (E ~ 0.02, G ~ 1) are min-max normalised to the box.
    np.testing.assert_allclose(report.model.input_low_, space.lows)
    np.testing.assert_allclose(report.model.input_span_, space.highs - space.lows)


def test_hidden_size_is_chosen_without_the_test_set():
    space, X, y = _bbd_data(noise_sd=0.05)
    a = fit_surrogate(X, y, seed=1, n_members=1, hidden_candidates=[3, 6, 9], cv_folds=3)
    corrupted = y.copy()
    corrupted[a.test_index] += np.random.default_rng(0).normal(0, 50, a.test_index.size)
    b = fit_surrogate(X, corrupted, seed=1, n_members=1, hidden_candidates=[3, 6, 9], cv_folds=3)
    assert a.cv_mse == b.cv_mse and a.hidden_neurons == b.hidden_neurons
    assert a.r2_train == pytest.approx(b.r2_train)
    assert b.mse_test > 100 * a.mse_test


def test_estimators_follow_the_sklearn_conventions():
    space, X, y = _bbd_data()
    model = MLPSurrogate(hidden_neurons=6, random_state=2)
    assert model.get_params()["hidden_neurons"] == 6
    copy = clone(model).set_params(hidden_neurons=5)
    assert copy.fit(X, y).hidden_neurons_ == 5 and not hasattr(model, "network_")
    p1 = MLPSurrogate(hidden_neurons=6, random_state=2).fit(X, y).predict(X)
    p2 = MLPSurrogate(hidden_neurons=6, random_state=2).fit(X, y).predict(X)
    np.testing.assert_array_equal(p1, p2)
    with pytest.raises(ValueError, match="one response per row"):
        MLPSurrogate().fit(X, y[:-1])
    with pytest.raises(ValueError, match="too few rows"):
        fit_surrogate(X[:5], y[:5])


def test_ensemble_spread():
    space, X, y = _bbd_data(noise_sd=0.2)
    ensemble = MLPEnsemble(n_members=5, hidden_neurons=6, random_state=0,
                           input_bounds=space.bounds).fit(X, y)
    members = ensemble.predict_members(X)
    assert members.shape == (5, 29)
    mean, std = ensemble.predict(X, return_std=True)
    np.testing.assert_allclose(mean, members.mean(axis=0))
    np.testing.assert_allclose(std, members.std(axis=0, ddof=1))
    assert np.all(std > 0)
    # Far outside the design box the members disagree more than on the design points.
    far = space.decode(np.full((1, 4), 3.0))
    assert ensemble.predict(far, return_std=True)[1][0] > np.median(std)


# ---------------------------------------------------------------- genetic algorithm

def test_ga_line_of_solutions_is_counted():
    bounds = np.array([[0.0, 1.0], [0.0, 1.0]])
    predict = lambda X: X[:, 0] + X[:, 1]
    result = optimise_to_target(predict, bounds, 1.2, names=["x", "y"], tolerance=0.01, seed=4)
    assert abs(result.predicted - 1.2) <= 0.01 and result.abs_error <= 0.01
    assert result.best["x"] + result.best["y"] == pytest.approx(result.predicted)
    assert 0 <= min(result.best.values()) and max(result.best.values()) <= 1
    # Every reported solution is on target and solutions lie far apart along x + y = 1.2.
    assert result.n_solutions_within_tol >= 3
    np.testing.assert_array_less(np.abs(predict(result.solutions) - 1.2), 0.01 + 1e-12)
    xs = np.sort(result.solutions[:, 0])
    assert xs[-1] - xs[0] > 0.1
    history = result.best_per_generation
    assert history.shape == (5, 100) and np.all(np.diff(history, axis=1) <= 1e-15)  # elitist
    again = optimise_to_target(predict, bounds, 1.2, names=["x", "y"], tolerance=0.01, seed=4)
    assert again.best == result.best


def test_ga_single_solution_and_unreachable_target():
    bounds = np.array([[0.0, 1.0], [0.0, 1.0]])
    bowl = lambda X: (X[:, 0] - 0.3) ** 2 + (X[:, 1] - 0.7) ** 2
    result = optimise_to_target(bowl, bounds, 0.0, tolerance=1e-4, seed=1)
    assert result.best["x0"] == pytest.approx(0.3, abs=0.02)
    assert result.best["x1"] == pytest.approx(0.7, abs=0.02)
    assert 1 <= result.n_solutions_within_tol <= 2    # five restarts, one answer
    unreachable = optimise_to_target(lambda X: X.sum(axis=1), bounds, 5.0, tolerance=0.1, seed=0)
    assert unreachable.n_solutions_within_tol == 0
    assert unreachable.predicted == pytest.approx(2.0, abs=0.05)


def test_ga_reports_spread_and_validates_settings():
    bounds = np.array([[0.0, 1.0]])
    result = optimise_to_target(lambda X: 10 * X[:, 0], bounds, 4.0, spread=lambda X: X[:, 0] * 0 + 0.3,
                                population=10, generations=20, seed=0)
    assert result.spread == pytest.approx(0.3)
    assert result.n_evaluations >= 10
    for bad in ({"selection": 1.5}, {"population": 2}, {"generations": 0}):
        with pytest.raises(ValueError):
            optimise_to_target(lambda X: X[:, 0], bounds, 0.5, **bad)
    with pytest.raises(ValueError, match="low < high"):
        optimise_to_target(lambda X: X[:, 0], np.array([[1.0, 0.0]]), 0.5)


def test_distinct_solutions_merges_neighbours():
    points = np.array([[0.0, 0.0], [0.01, 0.0], [0.5, 0.5], [0.9, 0.9]])
    errors = np.array([0.02, 0.01, 0.05, 0.5])
    keep = distinct_solutions(points, errors, np.array([[0, 1], [0, 1]]), 0.1, 0.05)
    assert list(keep) == [1, 2]
