"""Experimental designs of the calibration: Plackett-Burman, steepest ascent, Box-Behnken.

- Plackett & Burman (1946), "The design of optimum multifactorial experiments",
  Biometrika 33, 305-325: two-level screening designs in N = 4m runs; here built by
  ``pyDOE3.pbdesign`` (Hadamard construction), never from hand-written generator rows;
  8-, 12-, 16- and 20-run designs are relabelled into the published cyclic layout.
- Steepest ascent: Montgomery, *Design and Analysis of Experiments*, section 11.2.
- Box & Behnken (1960), "Some new three level designs for the study of quantitative
  variables", Technometrics 2, 455-475: for 3-5 factors built by ``pyDOE3.bbdesign``
  (every pair of factors at its four (+-1, +-1) corners); for 6 and 7 factors the
  published designs, 2^3 factorials (``pyDOE3.ff2n``) on the paper's blocks of three
  factors, 48 and 56 runs (``bbdesign`` would give 60 and 84).

Designs are held in coded units (-1/0/+1) with their real values; a run is one row, and
replicates are separate runs with their own seeds.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .factors import FactorSpace


def _pydoe3():
    """pyDOE3, imported when a design is built (it imports scipy.stats: about 0.9 s that every
    ``dibble`` command paid at start-up, since the command line assembles all sub-commands)."""
    import pyDOE3
    return pyDOE3

STEEPEST_MODES = ("equal-steps", "gradient")


@dataclass
class Design:
    """A design matrix over a factor space.

    ``coded`` is (n_runs, k) in coded units, ``real`` the same runs in real units.
    ``dummy_coded`` holds the unassigned (dummy) columns of a Plackett-Burman design,
    (n_runs, n_dummy), used only to pool their sum of squares into the error.
    """

    kind: str
    space: FactorSpace
    coded: np.ndarray
    dummy_coded: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def __post_init__(self) -> None:
        self.coded = np.atleast_2d(np.asarray(self.coded, dtype=float))
        if self.coded.shape[1] != len(self.space):
            raise ValueError("design columns do not match the factor space")
        self.dummy_coded = np.asarray(self.dummy_coded, dtype=float)
        if self.dummy_coded.size == 0:
            self.dummy_coded = np.zeros((self.coded.shape[0], 0))

    @property
    def names(self) -> list[str]:
        return self.space.names

    @property
    def n_runs(self) -> int:
        return int(self.coded.shape[0])

    @property
    def real(self) -> np.ndarray:
        return self.space.decode(self.coded)

    @property
    def dummy_names(self) -> list[str]:
        return [f"dummy{i + 1}" for i in range(self.dummy_coded.shape[1])]

    def run_factors(self) -> list[dict[str, float]]:
        """One ``{factor: real value}`` dict per run."""
        return self.space.rows_to_dicts(self.real)


def derive_seed(base_seed: int, *keys: int) -> int:
    """A reproducible 31-bit seed for (base_seed, keys...) via numpy's SeedSequence."""
    entropy = [int(base_seed) & 0xFFFFFFFF] + [int(k) & 0xFFFFFFFF for k in keys]
    return int(np.random.SeedSequence(entropy).generate_state(1, dtype=np.uint32)[0] >> 1)


def replicate_runs(design: Design, replicates: int, base_seed: int = 0,
                   stage_key: int = 0) -> list[dict]:
    """Expand a design into run rows: ``run``, ``replicate``, ``seed``, ``factors``.

    Each replicate of a run is simulated with a different seed (seeds derived from
    ``base_seed``, ``stage_key``, run and replicate index, so they are reproducible).
    """
    if int(replicates) < 1:
        raise ValueError(f"replicates must be >= 1, got {replicates}")
    rows = []
    for run, factors in enumerate(design.run_factors()):
        for rep in range(int(replicates)):
            rows.append({"run": run, "replicate": rep,
                         "seed": derive_seed(base_seed, stage_key, run, rep),
                         "factors": dict(factors)})
    return rows


# --------------------------------------------------------------------------- PB

def plackett_burman(space: FactorSpace, n_runs: int | None = None) -> Design:
    """Plackett-Burman screening design (Plackett & Burman 1946) via ``pyDOE3.pbdesign``.

    With ``n_runs`` unset, the smallest design with at least one unassigned column is
    used, so 7 factors give the 12-run design whose 4 dummy columns estimate the error.
    The first k columns are the factors, the remaining ones are dummies.
    """
    k = len(space)
    if n_runs is None:
        n_runs = 4 * (k // 4 + 1)
        if n_runs - 1 - k < 1:
            n_runs += 4
    n_runs = int(n_runs)
    if n_runs % 4 or n_runs < k + 1:
        raise ValueError(
            f"n_runs must be a multiple of 4 and at least k + 1 = {k + 1}, got {n_runs}")
    try:
        matrix = np.asarray(_pydoe3().pbdesign(n_runs - 1), dtype=float)
    except AssertionError:  # pyDOE3 builds N = 2^a, 12 * 2^a and 20 * 2^a only
        raise ValueError(
            f"pyDOE3 has no {n_runs}-run Plackett-Burman design: n_runs must be 2^a, 12 * 2^a or "
            "20 * 2^a (8, 12, 16, 20, 24, 32, 40, 48, ...)") from None
    if matrix.shape[0] != n_runs:
        raise ValueError(
            f"pyDOE3 has no {n_runs}-run Plackett-Burman design (it gives {matrix.shape[0]} "
            f"runs for {n_runs - 1} columns)")
    matrix = _published_orientation(matrix)
    return Design("pb", space, matrix[:, :k], matrix[:, k:])


def _published_first_row(n_runs: int) -> np.ndarray | None:
    """The first row of Plackett & Burman's (1946) cyclic design in ``n_runs`` runs, where
    it follows from a construction rather than a table: for a prime q = n_runs - 1 = 3 mod 4,
    + at column 0 and at the quadratic residues mod q (8, 12, 20, 24, 44, ... runs); for 16
    runs, the maximal-length sequence of x^4 + x^3 + 1 from 1111 (1 as +). None otherwise."""
    q = n_runs - 1
    if n_runs == 16:
        bits = [1, 1, 1, 1]
        while len(bits) < q:
            bits.append(bits[-4] ^ bits[-1])
        return np.where(np.array(bits) == 1, 1.0, -1.0)
    if q < 3 or q % 4 != 3 or any(q % d == 0 for d in range(2, int(q ** 0.5) + 1)):
        return None
    row = -np.ones(q)
    row[0] = 1.0
    row[sorted({(j * j) % q for j in range(1, q)})] = 1.0
    return row


def _published_table(n_runs: int) -> np.ndarray | None:
    """The published cyclic layout: the first row, each next row the previous one shifted
    right by one column, and a last row of all -1."""
    first = _published_first_row(n_runs)
    if first is None:
        return None
    return np.vstack([np.roll(first, i) for i in range(n_runs - 1)] + [-np.ones(n_runs - 1)])


def _rotation_relabelling(matrix: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """``target`` as ``matrix`` with every sign flipped or not, its columns reversed or not
    and its rows rotated (the all -1 row kept last), or None: how pyDOE3's circulant 12- and
    20-run designs relate to the published ones."""
    for sign in (1.0, -1.0):
        for columns in (slice(None), slice(None, None, -1)):
            relabelled = sign * matrix[:, columns]
            last = [i for i in range(relabelled.shape[0]) if np.all(relabelled[i] == -1)]
            if len(last) != 1:
                continue
            rows = [i for i in range(relabelled.shape[0]) if i != last[0]]
            for shift in range(len(rows)):
                candidate = relabelled[rows[shift:] + rows[:shift] + last]
                if np.array_equal(candidate, target):
                    return candidate
    return None


def _relabelling(matrix: np.ndarray, target: np.ndarray, budget: int = 20000) -> np.ndarray | None:
    """``target`` as a relabelling of ``matrix`` (rows reordered, columns reordered, some
    columns' signs flipped: the same design), or None if none is found within ``budget``
    steps of the search. One row of ``matrix`` is sent to the all -1 last row (which fixes
    the signs), then target columns are matched one by one to unused columns, keeping the
    rows of the matched columns equal as multisets (codes), with backtracking."""
    n, m = matrix.shape
    target_bits = (target > 0).astype(np.int64)
    steps = 0
    for r0 in range(n):
        signed = matrix * -matrix[r0]
        bits = (signed > 0).astype(np.int64)
        chosen: list[int] = []

        def extend(codes_a, codes_t):
            nonlocal steps
            c = len(chosen)
            if c == m:
                return True
            for col in range(m):
                if col in chosen:
                    continue
                steps += 1
                if steps > budget:
                    return False
                next_a = codes_a * 2 + bits[:, col]
                next_t = codes_t * 2 + target_bits[:, c]
                if np.array_equal(np.sort(next_a), np.sort(next_t)):
                    chosen.append(col)
                    if extend(next_a, next_t):
                        return True
                    chosen.pop()
            return False

        if extend(np.zeros(n, np.int64), np.zeros(n, np.int64)):
            columns = signed[:, chosen]
            codes = {tuple(row): i for i, row in enumerate(columns)}
            candidate = columns[[codes[tuple(row)] for row in target]]
            if np.array_equal(candidate, target):
                return candidate
        if steps > budget:
            return None
    return None


def _published_orientation(matrix: np.ndarray) -> np.ndarray:
    """pyDOE3's matrix in the layout of the published tables where that is a relabelling.

    The published layout (Plackett & Burman 1946) is cyclic: a first row
    (:func:`_published_first_row`), each next row the previous one shifted right by one
    column, and a last row of all -1. pyDOE3 builds its designs by other constructions
    (12 runs: the same rows with the signs flipped and the columns reversed; 20: rows
    rotated; 8 and 16: Sylvester's); reordering rows and columns and flipping a column's
    signs keep a design (the same runs, each column still one factor's two levels), so
    where such a relabelling gives the published layout (8, 12, 16 and 20 runs) it is
    returned, and results compare row by row with papers. Elsewhere (24 runs: pyDOE3's
    doubled 12-run design is not the published one) pyDOE3's layout is kept.
    """
    target = _published_table(matrix.shape[0])
    if target is None or target.shape != matrix.shape:
        return matrix
    found = _rotation_relabelling(matrix, target)
    if found is None:
        found = _relabelling(matrix, target)
    return matrix if found is None else found


# --------------------------------------------------------------------------- steepest ascent

@dataclass
class SteepestPath:
    """Levels along a steepest-ascent path: ``coded``/``real`` are (n_levels, k)."""

    space: FactorSpace
    mode: str
    coded: np.ndarray
    directions: dict[str, int]
    steps_real: dict[str, float]

    @property
    def real(self) -> np.ndarray:
        return self.space.decode(self.coded)

    @property
    def names(self) -> list[str]:
        return self.space.names

    def as_design(self) -> Design:
        return Design(f"steepest-{self.mode}", self.space, self.coded)


def steepest_ascent(space: FactorSpace, n_levels: int = 6, mode: str = "equal-steps",
                    directions: Mapping[str, int] | None = None,
                    coefficients: Mapping[str, float] | None = None,
                    start: float = -1.0, key_step: float | None = None) -> SteepestPath:
    """Levels of a steepest-ascent (or descent) path over ``space``.

    ``equal-steps`` (as in Xia et al. 2025): every factor's range [low, high] is divided
    into ``n_levels - 1`` equal steps; a factor with direction +1 runs low -> high, one
    with -1 runs high -> low. ``directions`` (+1/-1 per factor) default to the signs of
    ``coefficients``.

    ``gradient`` (Montgomery, section 11.2): the path moves along the coded coefficient
    vector; the key factor (largest |coefficient|) takes coded steps of ``key_step``
    (default 2 / (n_levels - 1)) starting at coded ``start`` (default -1, so the key
    factor spans its whole range), the others move ``coefficient_i / |coefficient_key|``
    times as far. ``start=0, key_step=1`` is Montgomery's classic path from the centre.
    Levels outside a factor's physical bounds raise ValueError.
    """
    if mode not in STEEPEST_MODES:
        raise ValueError(f"mode must be one of {', '.join(STEEPEST_MODES)}, got {mode!r}")
    n_levels = int(n_levels)
    if n_levels < 3:
        raise ValueError(f"levels must be >= 3 (the best level and its two neighbours), got {n_levels}")
    names = space.names
    if mode == "equal-steps":
        dirs: dict[str, int] = {}
        for name in names:
            if directions is not None and name in directions:
                d = int(np.sign(directions[name]))
            elif coefficients is not None and name in coefficients:
                d = int(np.sign(coefficients[name]))
            else:
                raise ValueError(f"factor {name}: equal-steps mode needs a direction (+ or -)")
            if d == 0:
                raise ValueError(f"factor {name}: direction must be + or -, got 0")
            dirs[name] = d
        t = np.linspace(-1.0, 1.0, n_levels)
        coded = np.column_stack([dirs[n] * t for n in names])
    else:
        if coefficients is None or any(n not in coefficients for n in names):
            missing = [n for n in names if coefficients is None or n not in coefficients]
            raise ValueError(f"gradient mode needs a coefficient for every factor, missing: "
                             f"{', '.join(missing)}")
        beta = np.array([float(coefficients[n]) for n in names])
        if not np.all(np.isfinite(beta)) or np.max(np.abs(beta)) == 0:
            raise ValueError("gradient mode needs finite coefficients, not all zero")
        unit = beta / np.max(np.abs(beta))
        step = 2.0 / (n_levels - 1) if key_step is None else float(key_step)
        if step <= 0:
            raise ValueError(f"key_step must be > 0, got {key_step}")
        t = float(start) + step * np.arange(n_levels)
        coded = np.outer(t, unit)
        dirs = {n: int(np.sign(b)) for n, b in zip(names, beta)}
    real = space.decode(coded)
    for j, factor in enumerate(space):
        factor.check_within_bounds(real[:, j])
    steps = {n: float(real[1, j] - real[0, j]) for j, n in enumerate(names)}
    return SteepestPath(space, mode, coded, dirs, steps)


@dataclass
class NextRange:
    """The level nearest the target and the range spanned by it and its two neighbours."""

    best_index: int
    window: tuple[int, int, int]
    ranges: dict[str, tuple[float, float]]
    at_edge: bool
    deviations: np.ndarray


def select_next_range(path: SteepestPath, responses: Sequence[float], target: float) -> NextRange:
    """Keep the level whose response is nearest ``target`` with its two neighbours.

    The new (low, high) of each factor spans those three levels. When the nearest level is
    the first or last of the path, the window is the three levels at that end and
    ``at_edge`` is True: the target may lie beyond the path.  A NaN response marks a level
    without a response (e.g. no pile formed); such a level is never the nearest, and at least
    one level must have a response.
    """
    y = np.asarray(responses, dtype=float)
    n = path.coded.shape[0]
    if y.shape != (n,):
        raise ValueError(f"need one response per level ({n}), got {y.size}")
    if np.any(np.isinf(y)) or not np.any(np.isfinite(y)):
        raise ValueError("responses must be finite numbers (NaN for a level without a response), "
                         "at least one of them finite")
    deviations = np.where(np.isfinite(y), np.abs(y - float(target)), np.inf)
    best = int(np.argmin(deviations))
    centre = min(max(best, 1), n - 2)
    window = (centre - 1, centre, centre + 1)
    real = path.real
    ranges = {}
    for j, name in enumerate(path.names):
        values = real[list(window), j]
        ranges[name] = (float(values.min()), float(values.max()))
    return NextRange(best, window, ranges, best in (0, n - 1), deviations)


def path_moved_away(responses: Sequence[float], target: float, patience: int) -> bool:
    """True when the path has gone ``patience`` levels past its best without coming back.

    Montgomery's rule for a path of steepest ascent (steps are taken until the response no
    longer improves), read for a target: of the levels known so far in path order (the first
    NaN, a level not finished or without a response, ends them), the one nearest ``target``
    is followed by ``patience`` levels each farther from the target than the level before.
    Then the levels beyond cannot be nearer unless the response turns back, and
    :func:`select_next_range` picks the same window without them. ``patience`` 0 never stops.
    """
    patience = int(patience)
    if patience < 0:
        raise ValueError(f"patience must be >= 0, got {patience}")
    if patience == 0:
        return False
    y = np.asarray(responses, dtype=float)
    known = y.size if np.all(np.isfinite(y)) else int(np.argmin(np.isfinite(y)))
    deviations = np.abs(y[:known] - float(target))
    if known == 0:
        return False
    best = int(np.argmin(deviations))
    if known - 1 - best < patience:
        return False
    return bool(np.all(np.diff(deviations[best:best + patience + 1]) > 0.0))


# --------------------------------------------------------------------------- BBD

#: Box & Behnken (1960), designs 6 and 7: the blocks of three factors (1-based) run as a
#: 2^3 factorial with the other factors at their centre. For 6 factors each pair of factors
#: shares a block, (1, 4), (2, 5) and (3, 6) two; for 7 each pair shares exactly one.
BBD_BLOCKS = {
    6: ((1, 2, 4), (2, 3, 5), (3, 4, 6), (1, 4, 5), (2, 5, 6), (1, 3, 6)),
    7: ((4, 5, 6), (1, 6, 7), (2, 5, 7), (1, 2, 4), (3, 4, 7), (1, 3, 5), (2, 3, 6)),
}


def bbd_edge_runs(k: int) -> int:
    """Runs of a k-factor Box-Behnken design without its centre points."""
    return 8 * len(BBD_BLOCKS[k]) if k in BBD_BLOCKS else 2 * k * (k - 1)


def box_behnken(space: FactorSpace, center: int = 5) -> Design:
    """Box-Behnken design (Box & Behnken 1960): k factors at three levels.

    3, 4 and 5 factors: ``pyDOE3.bbdesign`` (12, 24 and 40 runs); 4 factors give 24
    edge-midpoint runs plus ``center`` centre points (29 runs with the default 5).
    6 and 7 factors: the published designs of :data:`BBD_BLOCKS` (48 and 56 runs).
    More factors: ``pyDOE3.bbdesign``'s all-pairs construction (2k(k-1) runs; the paper's
    designs for 9-12 and 16 factors, with fewer runs, are not built here).
    """
    k = len(space)
    if k < 3:
        raise ValueError(f"a Box-Behnken design needs at least 3 factors, got {k}")
    center = int(center)
    if center < 0:
        raise ValueError(f"center must be >= 0, got {center}")
    if k in BBD_BLOCKS:
        corners = np.asarray(_pydoe3().ff2n(3), dtype=float)
        rows = []
        for block in BBD_BLOCKS[k]:
            part = np.zeros((corners.shape[0], k))
            part[:, [b - 1 for b in block]] = corners
            rows.append(part)
        matrix = np.vstack(rows + [np.zeros((center, k))])
    else:
        matrix = np.asarray(_pydoe3().bbdesign(k, center=center), dtype=float)
    return Design("bbd", space, matrix)
