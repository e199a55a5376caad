"""Reference tables shipped with Dibble (copies of the project's shared reference data).

Source of the numbers: Xia et al. (2025), "Development and Validation of a Discrete Element
Simulation Model for Pressing Holes in Sowing Substrates", Agronomy 15(4):971.

- ``prior_parameter_sets.csv``: earlier published parameter sets (particle–particle values only).
- ``pressing_measured.csv``: measured mean hole depth Z_E [mm] per pressing depth and speed.
- ``pressing_measured_ranges.csv``: measured centre / end-point depth ranges [mm] per depth.

For a non-editable (wheel) install the CSVs must be declared as package data, e.g. in
``pyproject.toml``: ``[tool.setuptools.package-data] "dem.data" = ["*.csv"]``.
"""

from __future__ import annotations

import csv
from importlib import resources

__all__ = ["read_csv"]


def read_csv(name: str) -> list[dict[str, str]]:
    """Rows of a shipped CSV as dicts of strings (empty cells are empty strings)."""
    text = resources.files(__name__).joinpath(name).read_text(encoding="utf-8")
    return list(csv.DictReader(text.splitlines()))
