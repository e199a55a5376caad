"""Genetic algorithm (DEAP) that finds parameters whose predicted response hits a target.

Minimises |prediction - target| over the Box-Behnken box. The defaults follow the
reference (Xia et al. 2025): population 20, selection 0.8, crossover 0.4, mutation 0.2,
read as in the Sheffield GA toolbox that such studies use: ``selection`` is the
generation gap (the fraction of the population replaced by offspring each generation;
the fittest rest survive), ``crossover`` the probability that a pair of parents is
recombined (simulated binary crossover, bounded), ``mutation`` the probability that an
offspring is mutated (polynomial mutation, bounded) (Deb & Agrawal 1995). Parents are
drawn by binary tournament.

Because the inverse problem rarely has one answer, every evaluated point is archived and
the number of *distinct* parameter sets within ``tolerance`` of the target is reported,
over several independent restarts.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from deap import base, tools
from threadpoolctl import threadpool_limits


class _MinimiseFitness(base.Fitness):
    weights = (-1.0,)


class _Individual(list):
    """A list of real parameter values with a DEAP fitness."""

    def __init__(self, *args):
        super().__init__(*args)
        self.fitness = _MinimiseFitness()


@dataclass
class GAResult:
    """Best point, its prediction, and the set of distinct near-target solutions."""

    names: list[str]
    best: dict[str, float]
    predicted: float
    spread: float
    abs_error: float
    target: float
    tolerance: float
    n_solutions_within_tol: int
    solutions: np.ndarray = field(repr=False)
    solution_predictions: np.ndarray = field(repr=False)
    best_per_generation: np.ndarray = field(repr=False)
    mean_per_generation: np.ndarray = field(repr=False)
    n_evaluations: int = 0

    def to_dict(self) -> dict:
        return {
            "optimum": self.best, "predicted": self.predicted,
            "prediction_spread": self.spread, "abs_error": self.abs_error,
            "target": self.target, "tolerance": self.tolerance,
            "n_solutions_within_tol": self.n_solutions_within_tol,
            "n_evaluations": self.n_evaluations,
            "n_restarts": int(self.best_per_generation.shape[0]),
        }


def distinct_solutions(points: np.ndarray, errors: np.ndarray, bounds: np.ndarray,
                       tolerance: float, resolution: float) -> np.ndarray:
    """Indices of points within ``tolerance`` that are pairwise distinct.

    Two points are the same solution when every coordinate differs by at most
    ``resolution`` times the box width; the point with the smaller error is kept.
    """
    within = np.flatnonzero(errors <= tolerance)
    if within.size == 0:
        return within
    order = within[np.argsort(errors[within], kind="stable")]
    scaled = (points - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0])
    kept: list[int] = []
    for i in order:
        if not kept or np.min(np.max(np.abs(scaled[kept] - scaled[i]), axis=1)) > resolution:
            kept.append(int(i))
    return np.asarray(kept, dtype=int)


def optimise_to_target(predict: Callable[[np.ndarray], np.ndarray], bounds, target: float,
                       names: Sequence[str] | None = None,
                       spread: Callable[[np.ndarray], np.ndarray] | None = None,
                       population: int = 20, generations: int = 100,
                       selection: float = 0.8, crossover: float = 0.4, mutation: float = 0.2,
                       tolerance: float = 0.1, resolution: float = 0.05,
                       spread_weight: float = 0.0, restarts: int = 5,
                       seed: int = 0) -> GAResult:
    """Run the GA on ``predict`` ((n, k) -> (n,)) inside ``bounds`` ((k, 2) low/high).

    ``spread`` ((n, k) -> (n,)), e.g. an ensemble's standard deviation, is reported at the
    best point; with ``spread_weight`` w > 0 the GA minimises |prediction - target| + w *
    spread instead, preferring points the ensemble agrees on. ``tolerance`` and
    ``resolution`` define the distinct near-target solutions counted (see
    :func:`distinct_solutions`). A single GA run collapses onto one point, so the search
    is repeated from ``restarts`` independent random populations; the best point over all
    restarts is returned, and distinct solutions are counted over every point evaluated.
    ``best_per_generation``/``mean_per_generation`` are (restarts, generations). The
    search is reproducible for a given ``seed``.
    """
    bounds = np.atleast_2d(np.asarray(bounds, dtype=float))
    k = bounds.shape[0]
    if bounds.shape != (k, 2) or np.any(bounds[:, 1] <= bounds[:, 0]):
        raise ValueError("bounds must be (k, 2) with low < high for every factor")
    names = list(names) if names is not None else [f"x{i}" for i in range(k)]
    if len(names) != k:
        raise ValueError(f"{len(names)} names for {k} bounded factors")
    for label, value in (("selection", selection), ("crossover", crossover), ("mutation", mutation)):
        if not 0 <= float(value) <= 1:
            raise ValueError(f"{label} must be in [0, 1], got {value}")
    if spread_weight and spread is None:
        raise ValueError("spread_weight needs a spread function")
    population, generations = int(population), int(generations)
    if population < 4:
        raise ValueError(f"population must be >= 4, got {population}")
    if generations < 1:
        raise ValueError(f"generations must be >= 1, got {generations}")
    restarts = int(restarts)
    if restarts < 1:
        raise ValueError(f"restarts must be >= 1, got {restarts}")
    low, up = bounds[:, 0].tolist(), bounds[:, 1].tolist()
    archive_x: list[np.ndarray] = []
    archive_err: list[np.ndarray] = []
    archive_score: list[np.ndarray] = []

    def evaluate(individuals):
        if not individuals:
            return
        X = np.asarray(individuals, dtype=float)
        err = np.abs(np.asarray(predict(X), dtype=float).ravel() - float(target))
        score = err + float(spread_weight) * np.asarray(spread(X)).ravel() if spread_weight else err
        for ind, e in zip(individuals, score):
            ind.fitness.values = (float(e),)
        archive_x.append(X)
        archive_err.append(err)
        archive_score.append(score)

    n_offspring = min(population, max(2, int(round(float(selection) * population))))
    best_hist = np.zeros((restarts, generations))
    mean_hist = np.zeros((restarts, generations))
    # DEAP's operators draw from the module-level `random`; run them under our seed and
    # restore the caller's random state afterwards.
    saved_state = random.getstate()
    blas = threadpool_limits(limits=1, user_api="blas")  # tiny matrices: threads only cost
    try:
        for restart in range(restarts):
            random.seed(int(seed) * 1_000_003 + restart)
            pop = [_Individual(random.uniform(lo, hi) for lo, hi in zip(low, up))
                   for _ in range(population)]
            evaluate(pop)
            for gen in range(generations):
                parents = tools.selTournament(pop, n_offspring, tournsize=2)
                offspring = [_Individual(p) for p in parents]
                for a, b in zip(offspring[::2], offspring[1::2]):
                    if random.random() < crossover:
                        tools.cxSimulatedBinaryBounded(a, b, eta=15.0, low=low, up=up)
                        del a.fitness.values, b.fitness.values
                for ind in offspring:
                    if random.random() < mutation:
                        tools.mutPolynomialBounded(ind, eta=20.0, low=low, up=up, indpb=1.0 / k)
                        if ind.fitness.valid:
                            del ind.fitness.values
                evaluate([ind for ind in offspring if not ind.fitness.valid])
                pop = tools.selBest(pop, population - n_offspring) + offspring
                values = np.array([ind.fitness.values[0] for ind in pop])
                best_hist[restart, gen] = values.min()
                mean_hist[restart, gen] = values.mean()
    finally:
        random.setstate(saved_state)
        blas.restore_original_limits()

    X_all = np.vstack(archive_x)
    err_all = np.concatenate(archive_err)
    best_i = int(np.argmin(np.concatenate(archive_score)))
    best_x = X_all[best_i]
    keep = distinct_solutions(X_all, err_all, bounds, float(tolerance), float(resolution))
    predicted = float(np.asarray(predict(best_x[None, :])).ravel()[0])
    best_spread = float(np.asarray(spread(best_x[None, :])).ravel()[0]) if spread else float("nan")
    return GAResult(
        names=names, best={n: float(v) for n, v in zip(names, best_x)},
        predicted=predicted, spread=best_spread, abs_error=float(err_all[best_i]),
        target=float(target), tolerance=float(tolerance),
        n_solutions_within_tol=int(keep.size), solutions=X_all[keep],
        solution_predictions=(np.asarray(predict(X_all[keep]), dtype=float).ravel()
                              if keep.size else np.zeros(0)),
        best_per_generation=best_hist, mean_per_generation=mean_hist,
        n_evaluations=int(err_all.size),
    )
