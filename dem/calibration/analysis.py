"""Statistical analysis of the designs, with statsmodels ordinary least squares.

- Plackett-Burman main effects (Plackett & Burman 1946; Montgomery, *Design and Analysis
  of Experiments*, section 8.6): y = b0 + sum_i b_i x_i on coded -1/+1 columns. The effect
  of a factor is the mean response at its high level minus that at its low level, 2 b_i.
  Dummy columns are left out of the model, so their sum of squares is pooled into the
  residual, which gives the t and p values their degrees of freedom.
- Box-Behnken quadratic response surface (Box & Behnken 1960; Montgomery ch. 11):
  full second-order model with its ANOVA (per-term and whole-model F tests, lack of fit
  against pure error from the replicated centre points).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Sequence

import numpy as np
import statsmodels.api as sm
from scipy import stats


def _as_matrix(x, names: Sequence[str]) -> np.ndarray:
    x = np.atleast_2d(np.asarray(x, dtype=float))
    if x.shape[1] != len(names):
        raise ValueError(f"design has {x.shape[1]} columns but {len(names)} factor names were given")
    if not np.all(np.isfinite(x)):
        raise ValueError("design values must be finite numbers")
    return x


def _as_response(y, n: int) -> np.ndarray:
    y = np.asarray(y, dtype=float).ravel()
    if y.size != n:
        raise ValueError(f"need one response per run ({n}), got {y.size}")
    if not np.all(np.isfinite(y)):
        raise ValueError("responses must be finite numbers")
    return y


def average_replicates(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group identical design rows, returning (unique rows, mean response, counts)."""
    keys, inverse, counts = np.unique(np.round(x, 12), axis=0, return_inverse=True,
                                      return_counts=True)
    inverse = np.asarray(inverse).ravel()
    means = np.bincount(inverse, weights=y) / counts
    return keys, means, counts


@dataclass
class PBResult:
    """Main-effect analysis of a two-level screening design."""

    names: list[str]
    effects: dict[str, float]
    coefficients: dict[str, float]
    std_errors: dict[str, float]
    t_values: dict[str, float]
    p_values: dict[str, float]
    sum_squares: dict[str, float]
    contributions_pct: dict[str, float]
    intercept: float
    residual_ss: float
    df_resid: int
    n_runs: int
    r_squared: float
    ranking: list[str]
    significant: list[str] = field(default_factory=list)
    p_threshold: float | None = 0.1
    top_k: int | None = None

    def t_critical(self, p_threshold: float | None = None) -> float:
        """Two-sided critical |t| at ``p_threshold`` for the residual degrees of freedom."""
        alpha = self.p_threshold if p_threshold is None else p_threshold
        alpha = 0.1 if alpha is None else alpha
        return float(stats.t.ppf(1 - alpha / 2, self.df_resid))

    def to_dict(self) -> dict:
        return {
            "effects": self.effects, "coefficients": self.coefficients,
            "std_errors": self.std_errors, "t_values": self.t_values,
            "p_values": self.p_values, "sum_squares": self.sum_squares,
            "contributions_pct": self.contributions_pct, "intercept": self.intercept,
            "residual_ss": self.residual_ss, "df_resid": self.df_resid,
            "n_runs": self.n_runs, "r_squared": self.r_squared,
            "ranking": self.ranking, "significant": self.significant,
            "p_threshold": self.p_threshold, "top_k": self.top_k,
        }


def select_significant(ranking: Sequence[str], p_values: dict[str, float],
                       p_threshold: float | None = 0.1, top_k: int | None = None) -> list[str]:
    """Significant factors, most important first: by ``top_k`` if given, else p < threshold."""
    if top_k is not None:
        top_k = int(top_k)
        if not 1 <= top_k <= len(ranking):
            raise ValueError(f"top_k must be between 1 and {len(ranking)}, got {top_k}")
        return list(ranking[:top_k])
    if p_threshold is None or not 0 < float(p_threshold) < 1:
        raise ValueError(f"p_threshold must be in (0, 1), got {p_threshold}")
    return [n for n in ranking if p_values[n] < float(p_threshold)]


def analyze_pb(coded, response, names: Sequence[str], p_threshold: float | None = 0.1,
               top_k: int | None = None, average: bool = True) -> PBResult:
    """Main-effect ANOVA of a Plackett-Burman design.

    ``coded`` is (n, k) with -1/+1 entries, one column per real factor (leave dummy columns
    out: they are pooled into the error). With ``average`` (the reference's practice),
    replicate rows are averaged first, so the residual holds the dummy columns only;
    otherwise every replicate is a row and the residual also holds the pure error.
    Factors are ranked by |t| (equivalently |effect| for an orthogonal design).
    """
    names = list(names)
    x = _as_matrix(coded, names)
    y = _as_response(response, x.shape[0])
    if not np.all(np.isclose(np.abs(x), 1.0)):
        raise ValueError("Plackett-Burman columns must be coded -1/+1")
    if average:
        x, y, _ = average_replicates(x, y)
    n, k = x.shape
    if n < k + 2:
        raise ValueError(
            f"too few runs for {k} factors: {n} distinct runs, need at least {k + 2} "
            f"(one residual degree of freedom beyond the {k + 1} model terms)")
    rank = np.linalg.matrix_rank(np.column_stack([np.ones(n), x]))
    if rank < k + 1:
        raise ValueError("the factor columns are confounded (design matrix is not of full rank)")
    fit = sm.OLS(y, sm.add_constant(x, has_constant="add")).fit()
    coef = np.asarray(fit.params)[1:]
    se = np.asarray(fit.bse)[1:]
    tvals = np.asarray(fit.tvalues)[1:]
    pvals = np.asarray(fit.pvalues)[1:]
    # Sum of squares of a two-level column: N * b^2 for a balanced orthogonal column.
    ss = np.array([n * c * c for c in coef])
    total_ss = float(np.sum((y - y.mean()) ** 2))
    order = np.argsort(-np.abs(tvals), kind="stable")
    ranking = [names[i] for i in order]
    pdict = {nm: float(p) for nm, p in zip(names, pvals)}
    result = PBResult(
        names=names,
        effects={nm: float(2 * c) for nm, c in zip(names, coef)},
        coefficients={nm: float(c) for nm, c in zip(names, coef)},
        std_errors={nm: float(s) for nm, s in zip(names, se)},
        t_values={nm: float(t) for nm, t in zip(names, tvals)},
        p_values=pdict,
        sum_squares={nm: float(s) for nm, s in zip(names, ss)},
        contributions_pct={nm: float(100 * s / total_ss) if total_ss > 0 else 0.0
                           for nm, s in zip(names, ss)},
        intercept=float(fit.params[0]),
        residual_ss=float(fit.ssr),
        df_resid=int(round(fit.df_resid)),
        n_runs=n,
        r_squared=float(fit.rsquared),
        ranking=ranking,
        p_threshold=p_threshold,
        top_k=top_k,
    )
    result.significant = select_significant(ranking, pdict, p_threshold, top_k)
    return result


# --------------------------------------------------------------------------- quadratic RSM

def quadratic_terms(names: Sequence[str]) -> list[str]:
    """Terms of the full second-order model: linear, two-factor interactions, squares."""
    names = list(names)
    return (names + [f"{a}*{b}" for a, b in combinations(names, 2)]
            + [f"{a}^2" for a in names])


def quadratic_matrix(coded, k: int) -> np.ndarray:
    """Model matrix (without intercept) for :func:`quadratic_terms` of k factors."""
    x = np.atleast_2d(np.asarray(coded, dtype=float))
    cols = [x[:, i] for i in range(k)]
    cols += [x[:, i] * x[:, j] for i, j in combinations(range(k), 2)]
    cols += [x[:, i] ** 2 for i in range(k)]
    return np.column_stack(cols)


@dataclass
class QuadraticFit:
    """Second-order response surface in coded units with its ANOVA."""

    names: list[str]
    terms: list[str]
    intercept: float
    coefficients: dict[str, float]
    p_values: dict[str, float]
    term_f: dict[str, float]
    r_squared: float
    adj_r_squared: float
    pred_r_squared: float
    model_f: float
    model_p: float
    df_model: int
    df_resid: int
    residual_ss: float
    lack_of_fit_f: float | None
    lack_of_fit_p: float | None
    pure_error_df: int
    params: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def predict(self, coded) -> np.ndarray:
        """Model prediction at coded points (n, k)."""
        x = quadratic_matrix(coded, len(self.names))
        return self.params[0] + x @ self.params[1:]

    def to_dict(self) -> dict:
        return {
            "names": self.names, "terms": self.terms, "intercept": self.intercept,
            "coefficients": self.coefficients, "p_values": self.p_values,
            "term_f": self.term_f, "r_squared": self.r_squared,
            "adj_r_squared": self.adj_r_squared, "pred_r_squared": self.pred_r_squared,
            "model_f": self.model_f, "model_p": self.model_p, "df_model": self.df_model,
            "df_resid": self.df_resid, "residual_ss": self.residual_ss,
            "lack_of_fit_f": self.lack_of_fit_f, "lack_of_fit_p": self.lack_of_fit_p,
            "pure_error_df": self.pure_error_df,
        }


def fit_quadratic(coded, response, names: Sequence[str]) -> QuadraticFit:
    """Fit the full quadratic model by OLS and compute its ANOVA.

    Per-term F = t^2 (one degree of freedom each, conditional on all other terms);
    the lack-of-fit test splits the residual into pure error (replicated design points)
    and lack of fit (Montgomery, section 11.2.2). Predicted R^2 uses PRESS.
    """
    names = list(names)
    x = _as_matrix(coded, names)
    y = _as_response(response, x.shape[0])
    k = len(names)
    terms = quadratic_terms(names)
    model = quadratic_matrix(x, k)
    p = model.shape[1] + 1
    n = x.shape[0]
    if n <= p:
        raise ValueError(
            f"too few runs for a quadratic model in {k} factors: {n} runs, need more than {p}")
    design = np.column_stack([np.ones(n), model])
    if np.linalg.matrix_rank(design) < p:
        raise ValueError("the design cannot estimate the full quadratic model (rank deficient); "
                         "each factor needs three levels")
    fit = sm.OLS(y, design).fit()
    params = np.asarray(fit.params)
    tvals = np.asarray(fit.tvalues)[1:]
    pvals = np.asarray(fit.pvalues)[1:]
    influence = fit.get_influence()
    leverage = influence.hat_matrix_diag
    press = float(np.sum((fit.resid / np.clip(1 - leverage, 1e-12, None)) ** 2))
    sst = float(np.sum((y - y.mean()) ** 2))
    # Lack of fit against pure error from replicated points.
    _, inverse, counts = np.unique(np.round(x, 12), axis=0, return_inverse=True, return_counts=True)
    inverse = np.asarray(inverse).ravel()
    group_means = np.bincount(inverse, weights=y) / counts
    ss_pe = float(np.sum((y - group_means[inverse]) ** 2))
    df_pe = int(n - counts.size)
    df_resid = int(round(fit.df_resid))
    df_lof = df_resid - df_pe
    lof_f = lof_p = None
    if df_pe > 0 and df_lof > 0 and ss_pe > 0:
        lof_f = float(((fit.ssr - ss_pe) / df_lof) / (ss_pe / df_pe))
        lof_p = float(stats.f.sf(lof_f, df_lof, df_pe))
    return QuadraticFit(
        names=names, terms=terms, intercept=float(params[0]),
        coefficients={t: float(c) for t, c in zip(terms, params[1:])},
        p_values={t: float(v) for t, v in zip(terms, pvals)},
        term_f={t: float(v * v) for t, v in zip(terms, tvals)},
        r_squared=float(fit.rsquared), adj_r_squared=float(fit.rsquared_adj),
        pred_r_squared=float(1 - press / sst) if sst > 0 else float("nan"),
        model_f=float(fit.fvalue), model_p=float(fit.f_pvalue),
        df_model=int(round(fit.df_model)), df_resid=df_resid,
        residual_ss=float(fit.ssr), lack_of_fit_f=lof_f, lack_of_fit_p=lof_p,
        pure_error_df=df_pe, params=params,
    )


# --------------------------------------------------------------------------- coding of tables

def code_two_level(column: np.ndarray, name: str) -> np.ndarray:
    """A two-level column in coded -1/+1 or real low/high units -> coded -1/+1."""
    values = np.unique(column)
    if values.size != 2:
        raise ValueError(
            f"column {name!r} has {values.size} distinct value(s); a Plackett-Burman factor "
            f"column needs exactly 2 (coded -1/+1 or real low/high)")
    low, high = values
    return np.where(np.isclose(column, high), 1.0, -1.0)


def code_three_level(column: np.ndarray, name: str) -> tuple[np.ndarray, float, float]:
    """A three-level column (coded or real) -> coded with (low, high) of the real range."""
    low, high = float(np.min(column)), float(np.max(column))
    if not high > low:
        raise ValueError(f"column {name!r} is constant; a Box-Behnken factor needs 3 levels")
    coded = (column - 0.5 * (low + high)) / (0.5 * (high - low))
    return coded, low, high
