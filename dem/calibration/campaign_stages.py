"""The stages of a calibration campaign (:mod:`dem.calibration.campaign`): PB screening,
the steepest-ascent path, the Box-Behnken design, the surrogate with its genetic search,
and the verification runs.

A stage with runs is a :class:`Stage`: a design in coded units over a factor space, the
factors it holds fixed, its replicates and its seed key (each stage's replicates get their
own seeds).  :class:`CampaignStages` holds the step of each stage: build its design (once;
a resumed campaign reloads it), run it, analyse it and store its outputs.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .campaign_runs import point_means, stage_values
from .designs import Design, box_behnken, derive_seed, path_moved_away, plackett_burman, \
    replicate_runs, select_next_range, steepest_ascent
from .factors import FactorSpace

__all__ = ["Stage", "STAGE_KEYS", "BudgetExceeded", "CampaignStages"]

# Stage keys feed the seed derivation, so each stage's replicates get their own seeds.
STAGE_KEYS = {"pb": 1, "steepest": 2, "bbd": 3, "verify": 4}


class BudgetExceeded(RuntimeError):
    """The run budget (``max_runs``) does not allow a required stage."""


@dataclass
class Stage:
    name: str
    kind: str
    space: FactorSpace
    coded: np.ndarray
    fixed: dict
    replicates: int
    seed_key: int
    dummy_coded: np.ndarray | None = None

    def specs(self, base_seed: int) -> list[dict]:
        design = Design(self.kind, self.space, self.coded)
        rows = replicate_runs(design, self.replicates, base_seed, self.seed_key)
        specs = []
        for row in rows:
            factors = dict(self.fixed)
            factors.update(row["factors"])
            specs.append({"run_id": f"{self.name}:{row['run']:03d}-r{row['replicate']}",
                          "stage": self.name, "run": row["run"], "replicate": row["replicate"],
                          "seed": row["seed"], "factors": factors})
        return specs


class CampaignStages:
    """The stage steps of :class:`dem.calibration.campaign.Campaign`, which this is mixed into:
    each builds its stage's design (once, within the run budget), runs it with
    ``self._execute`` and stores its outputs with ``self._save_outputs``; a stage whose
    outputs are stored returns them without running or fitting anything again."""

    def _dropped_outputs(self, name: str) -> dict:
        dropped = self.dropped_runs.get(name, [])
        return {"dropped_runs": dropped} if dropped else {}

    def _check_budget(self, extra_runs: int, what: str, required: bool) -> bool:
        if self.config.max_runs is None:
            return True
        used = self._count_runs()
        if used + extra_runs <= int(self.config.max_runs):
            return True
        if required:
            raise BudgetExceeded(
                f"max_runs={self.config.max_runs} leaves {int(self.config.max_runs) - used} run(s), "
                f"but {what} needs {extra_runs}")
        return False

    def _stage(self, name: str, build: Callable[[], Stage], required: bool = True) -> Stage | None:
        stage = self._load_stage(name)
        if stage is None:
            stage = build()
            n = stage.coded.shape[0] * stage.replicates
            if not self._check_budget(n, f"stage {name}", required):
                return None
            self._save_stage(stage)
        return stage

    # -- stages
    def _pb(self) -> dict:
        from .analysis import analyze_pb

        def build():
            design = plackett_burman(self.space)
            return Stage("pb", "pb", self.space, design.coded, {}, self.config.pb_replicates,
                          STAGE_KEYS["pb"], design.dummy_coded)

        stage = self._stage("pb", build)
        values, kept = self._execute(stage)
        outputs = self._stage_outputs("pb")
        if outputs is None:
            means = point_means(values, kept)
            result = analyze_pb(stage.coded, means, self.space.names,
                                p_threshold=self.config.p_threshold, top_k=self.config.top_k,
                                average=False)
            selected = list(result.significant)
            padded = [n for n in result.ranking if n not in selected][
                :max(0, int(self.config.min_factors) - len(selected))]
            selected_in_order = [n for n in self.space.names if n in set(selected + padded)]
            outputs = result.to_dict()
            outputs.update({
                "selected": selected_in_order, "padded": padded,
                "fixed": {n: self.space[n].midpoint for n in self.space.names
                          if n not in selected_in_order},
                "t_critical": result.t_critical(self.config.p_threshold),
                **self._dropped_outputs("pb"),
            })
            self._save_outputs("pb", outputs, {"response_mean": means, "response": values})
        return outputs

    def _steepest(self, pb: dict) -> dict:
        sub = self.space.subset(pb["selected"])

        def build():
            path = steepest_ascent(sub, n_levels=self.config.steepest_levels,
                                   mode=self.config.steepest_mode,
                                   coefficients={n: pb["coefficients"][n] for n in sub.names})
            return Stage("steepest", f"steepest-{self.config.steepest_mode}", sub, path.coded,
                          pb["fixed"], self.config.steepest_replicates, STAGE_KEYS["steepest"])

        stage = self._stage("steepest", build)
        patience = self.steepest_patience

        def moved_away(records: dict) -> bool:
            # a level is known once every replicate is done (NaN in the mean otherwise)
            values, _ = stage_values(stage, records)
            return path_moved_away(values.mean(axis=1), self.config.target, patience)

        values, kept = self._execute(stage, allow_undefined=True, whole_points=True,
                                     stop_when=moved_away if patience else None)
        outputs = self._stage_outputs("steepest")
        if outputs is None:
            from .designs import SteepestPath

            path = SteepestPath(stage.space, self.config.steepest_mode, stage.coded, {}, {})
            # a level with an undefined replicate (no pile) has no mean and is never the best;
            # nor is a level skipped after the path moved away from the target
            means = point_means(values, kept)
            skipped = sorted({r["spec"]["run"] for r in self._run_values("steepest").values()
                              if r["status"] == "skipped"})
            nxt = select_next_range(path, means, self.config.target)
            outputs = {"best_index": nxt.best_index, "window": list(nxt.window),
                       "ranges": {k: list(v) for k, v in nxt.ranges.items()},
                       "at_edge": nxt.at_edge, "level_means": means.tolist(),
                       "target": self.config.target, "factors": stage.space.names,
                       **self._dropped_outputs("steepest")}
            if skipped:
                outputs.update({"skipped_levels": skipped, "patience": patience})
            self._save_outputs("steepest", outputs, {"response_mean": means, "response": values})
        return outputs

    def _bbd(self, pb: dict, steep: dict) -> dict:
        from .analysis import fit_quadratic

        sub = self.space.subset(pb["selected"]).with_ranges(
            {k: tuple(v) for k, v in steep["ranges"].items()})

        def build():
            design = box_behnken(sub, center=self.config.bbd_center)
            return Stage("bbd", "bbd", sub, design.coded, pb["fixed"],
                          self.config.bbd_replicates, STAGE_KEYS["bbd"])

        stage = self._stage("bbd", build)
        values, kept = self._execute(stage, whole_points=True)
        outputs = self._stage_outputs("bbd")
        if outputs is None:
            coded = np.repeat(stage.coded, stage.replicates, axis=0)
            # a dropped run leaves the fit (and a point without runs, the surrogate's data)
            used = np.isfinite(values.ravel())
            quad = fit_quadratic(coded[used], values.ravel()[used], stage.space.names)
            outputs = {"quadratic": quad.to_dict(), "box": stage.space.to_list(),
                       **self._dropped_outputs("bbd")}
            self._save_outputs("bbd", outputs, {"response_mean": point_means(values, kept),
                                                "response": values})
        return outputs

    def _optimise(self, round_index: int, fixed: dict, box: FactorSpace,
                  X: np.ndarray, y: np.ndarray) -> dict:
        """Fit the surrogate on (X, y), run the GA, and store both stages of this round."""
        from .genetic import optimise_to_target
        from .surrogate import fit_surrogate

        suffix = "" if round_index == 0 else f"-{round_index}"
        done = self._stage_outputs(f"ga{suffix}")
        if done is not None:
            return done
        cfg = self.config
        seed = derive_seed(cfg.seed, 5, round_index)
        self.progress(f"surrogate{suffix}", 0, 1, None)
        extra = {} if cfg.hidden_candidates is None else {"hidden_candidates": cfg.hidden_candidates}
        report = fit_surrogate(X, y, test_fraction=cfg.test_fraction, seed=seed,
                               n_members=cfg.ensemble_members, input_bounds=box.bounds,
                               cv_folds=cfg.cv_folds, **extra)
        metrics = report.metrics()
        self._save_outputs(f"surrogate{suffix}", metrics, {
            "X": X, "y": y, "train_index": report.train_index, "test_index": report.test_index,
            "predicted_train": report.predicted_train, "predicted_test": report.predicted_test,
        }, kind="surrogate")
        self.progress(f"surrogate{suffix}", 1, 1, 0.0)
        self.progress(f"ga{suffix}", 0, 1, None)
        ensemble = report.ensemble
        ga = optimise_to_target(
            ensemble.predict, box.bounds, cfg.target, names=box.names,
            spread=lambda Z: ensemble.predict(Z, return_std=True)[1],
            population=cfg.ga_population, generations=cfg.ga_generations,
            selection=cfg.ga_selection, crossover=cfg.ga_crossover, mutation=cfg.ga_mutation,
            tolerance=cfg.ga_tolerance, restarts=cfg.ga_restarts, seed=seed + 1)
        outputs = ga.to_dict()
        outputs["fixed"] = fixed
        self._save_outputs(f"ga{suffix}", outputs, {
            "best_per_generation": ga.best_per_generation,
            "mean_per_generation": ga.mean_per_generation,
            "solutions": ga.solutions, "solution_predictions": ga.solution_predictions,
        }, kind="ga")
        self.progress(f"ga{suffix}", 1, 1, 0.0)
        return outputs

    def _verify(self, round_index: int, ga: dict, box: FactorSpace) -> dict | None:
        name = "verify" if round_index == 0 else f"verify-{round_index}"
        point = np.array([[ga["optimum"][n] for n in box.names]])

        def build():
            return Stage(name, "verify", box, box.encode(point), ga["fixed"],
                          self.config.verify_replicates,
                          STAGE_KEYS["verify"] * 100 + round_index)

        stage = self._stage(name, build, required=(round_index == 0))
        if stage is None:
            return None
        values = self._execute(stage)[0].ravel()
        values = values[np.isfinite(values)]  # without dropped runs (one at least is left)
        outputs = self._stage_outputs(name)
        if outputs is None:
            # The factors exactly as simulated (coded round trip included).
            merged = stage.specs(self.config.seed)[0]["factors"]
            measured = float(values.mean())
            outputs = {
                "round": round_index,
                "factors": {n: merged[n] for n in self.space.names if n in merged},
                "measured_mean": measured,
                "measured_sd": float(values.std(ddof=1)) if values.size > 1 else None,
                "measured": values.tolist(),
                "predicted": ga["predicted"], "prediction_spread": ga["prediction_spread"],
                "target": self.config.target,
                "abs_error": abs(measured - self.config.target),
                "within_tolerance": abs(measured - self.config.target) <= self.config.verify_tolerance,
                **self._dropped_outputs(name),
            }
            self._save_outputs(name, outputs, {"response": values})
        return outputs
