"""A calibration campaign's configuration (:class:`CampaignConfig`), the budget presets per
fidelity and the run count expected of each stage before it is built."""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields

from .designs import STEEPEST_MODES, bbd_edge_runs
from .factors import FactorSpace, reference_factors

__all__ = ["CampaignConfig", "FIDELITY_PRESETS", "config_for_fidelity", "estimated_runs",
           "required_runs"]


@dataclass
class CampaignConfig:
    """Every setting of a campaign; defaults follow the reference (Xia et al. 2025).

    ``factors``: the factor space as a list of :meth:`Factor.to_dict` (default A-G).
    Screening: ``pb_replicates`` runs per PB row (averaged), significance by
    ``p_threshold`` or ``top_k``; if fewer than ``min_factors`` (>= 3, what a Box-Behnken
    design needs) are significant, the next-ranked factors are carried on too (recorded
    as ``padded``). The others are fixed at their midpoints. Steepest ascent:
    ``steepest_mode``, ``steepest_levels``, ``steepest_replicates``. Box-Behnken:
    ``bbd_center`` centre points, ``bbd_replicates``. Surrogate: ``test_fraction``,
    ``ensemble_members``, ``cv_folds``, ``hidden_candidates`` (None: the sqrt(n + l) + c
    rule). GA: ``ga_*`` (``ga_tolerance`` counts distinct near-target solutions).
    Verification: ``verify_replicates`` runs at the optimum, accepted within
    ``verify_tolerance`` of ``target``; up to ``max_refinements`` further rounds add the
    verified point to the surrogate's data. ``max_runs`` caps the total number of runs.
    ``fidelity`` and ``response_name`` record what the response was.
    """

    target: float = 32.86
    factors: list = field(default_factory=lambda: reference_factors().to_list())
    seed: int = 0
    pb_replicates: int = 3
    p_threshold: float = 0.1
    top_k: int | None = None
    min_factors: int = 3
    steepest_mode: str = "equal-steps"
    steepest_levels: int = 6
    steepest_replicates: int = 3
    bbd_center: int = 5
    bbd_replicates: int = 1
    test_fraction: float = 0.3
    ensemble_members: int = 8
    cv_folds: int = 5
    hidden_candidates: list | None = None
    ga_population: int = 20
    ga_generations: int = 100
    ga_selection: float = 0.8
    ga_crossover: float = 0.4
    ga_mutation: float = 0.2
    ga_tolerance: float = 0.1
    ga_restarts: int = 5
    verify_replicates: int = 3
    verify_tolerance: float = 0.5
    max_refinements: int = 0
    max_runs: int | None = None
    fidelity: str = "standard"
    response_name: str = ""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def space(self) -> FactorSpace:
        return FactorSpace.from_list(self.factors)

    def validate(self) -> None:
        def check(name, ok, allowed):
            if not ok:
                raise ValueError(f"{name} must be {allowed}, got {getattr(self, name)!r}")
        if isinstance(self.factors, FactorSpace):
            self.factors = self.factors.to_list()
        check("target", isinstance(self.target, (int, float)) and math.isfinite(self.target),
              "a finite number")
        space = self.space
        for name in ("pb_replicates", "steepest_replicates", "bbd_replicates", "verify_replicates"):
            check(name, int(getattr(self, name)) >= 1, ">= 1")
        check("p_threshold", 0 < float(self.p_threshold) < 1, "in (0, 1)")
        if self.top_k is not None:
            check("top_k", 1 <= int(self.top_k) <= len(space), f"between 1 and {len(space)}")
        check("min_factors", 3 <= int(self.min_factors) <= len(space),
              f"between 3 and {len(space)} (Box-Behnken needs 3 factors)")
        check("steepest_mode", self.steepest_mode in STEEPEST_MODES, " or ".join(STEEPEST_MODES))
        check("steepest_levels", int(self.steepest_levels) >= 3, ">= 3")
        check("bbd_center", int(self.bbd_center) >= 0, ">= 0")
        check("test_fraction", 0 < float(self.test_fraction) < 1, "in (0, 1)")
        check("ensemble_members", int(self.ensemble_members) >= 1, ">= 1")
        check("cv_folds", int(self.cv_folds) >= 2, ">= 2")
        check("ga_population", int(self.ga_population) >= 4, ">= 4")
        check("ga_generations", int(self.ga_generations) >= 1, ">= 1")
        for name in ("ga_selection", "ga_crossover", "ga_mutation"):
            check(name, 0 <= float(getattr(self, name)) <= 1, "in [0, 1]")
        check("ga_tolerance", float(self.ga_tolerance) > 0, "> 0")
        check("ga_restarts", int(self.ga_restarts) >= 1, ">= 1")
        check("verify_tolerance", float(self.verify_tolerance) > 0, "> 0")
        check("max_refinements", int(self.max_refinements) >= 0, ">= 0")
        if self.max_runs is not None:
            check("max_runs", int(self.max_runs) >= 1, ">= 1")

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "CampaignConfig":
        data = json.loads(text)
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})


# Budget presets per fidelity. `quick` is for smoke tests; `standard` is the reference.
FIDELITY_PRESETS: dict[str, dict] = {
    "quick": dict(pb_replicates=1, steepest_replicates=1, bbd_center=3, ensemble_members=4,
                  cv_folds=3, hidden_candidates=[3, 6, 9], ga_generations=40,
                  verify_replicates=1),
    "standard": {},
}


def config_for_fidelity(fidelity: str, **overrides) -> CampaignConfig:
    """A :class:`CampaignConfig` with the preset of ``fidelity`` and ``overrides``."""
    if fidelity not in FIDELITY_PRESETS:
        raise ValueError(f"fidelity must be one of {', '.join(FIDELITY_PRESETS)}, got {fidelity!r}")
    settings = dict(FIDELITY_PRESETS[fidelity])
    settings.update({k: v for k, v in overrides.items() if v is not None})
    return CampaignConfig(fidelity=fidelity, **settings)


def estimated_runs(config: CampaignConfig) -> dict[str, int]:
    """Runs per stage before the stages are built (Box-Behnken on ``max(min_factors, 4)``
    factors, the reference's four, until screening says how many)."""
    k = max(int(config.min_factors), 4)
    return {"pb": 12 * config.pb_replicates,
            "steepest": config.steepest_levels * config.steepest_replicates,
            "bbd": (bbd_edge_runs(k) + config.bbd_center) * config.bbd_replicates,
            "verify": config.verify_replicates}


def required_runs(config: CampaignConfig, factors: int | None = None) -> dict[str, int]:
    """Runs of the stages a campaign cannot go without (screening, steepest ascent, the
    Box-Behnken design on ``factors`` factors, the first verification), each of which fails the
    campaign with :class:`dem.calibration.campaign_stages.BudgetExceeded` when ``max_runs`` does
    not leave room for it.  ``factors`` None: ``min_factors``, the fewest a screening carries on,
    so a ``max_runs`` below the sum cannot finish; a screening that keeps more factors needs more
    (with every factor of the space: ``factors = len(config.space)``)."""
    k = int(config.min_factors) if factors is None else int(factors)
    return {**estimated_runs(config),
            "bbd": (bbd_edge_runs(k) + config.bbd_center) * config.bbd_replicates}
