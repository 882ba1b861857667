"""The paper's figures from the collected CSVs, and a summary table.

* ``figure1_pendulum.png``: agent 0's mean return per episode with a 95% confidence interval over
  trials (seeds) for ``upper_bound``, ``naive`` and ``dependent_gp``;
* ``figure2_correlations.png``: the learned ``C[0, 1]`` (at the last episode) against agent 1's pole
  mass, mean ± standard deviation over trials;
* ``figure3_cartpole.png``: as Figure 1 for ``target_only``, ``all_agents`` and ``most_similar``.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from fleet_rl._files import atomic_write_bytes
from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.results import (
    CORRELATION_COLUMNS,
    CORRELATIONS_CSV,
    EPISODE_COLUMNS,
    SELECTION_COLUMNS,
    SELECTION_CSV,
    read_table,
)
from fleet_rl.reports.stats import format_mean_ci, format_values, mean_table, paired

__all__ = [
    "LABELS",
    "returns_table",
    "totals",
    "paired_comparisons",
    "compare_sweeps",
    "save_figure",
    "plot_returns",
    "plot_correlations",
    "summary",
    "make_figures",
]

LABELS = {
    "upper_bound": "Upper Bound",
    "naive": "Naive Approach",
    "dependent_gp": "Dependent GPs",
    "target_only": "Target Only",
    "all_agents": "All Agents",
    "most_similar": "Dependent GPs (most similar)",
}
FIGURES = {
    "pendulum": ("figure1_pendulum.png", ["upper_bound", "naive", "dependent_gp"], "Pendulum swing-up (agent 0)"),
    "cartpole": ("figure3_cartpole.png", ["target_only", "all_agents", "most_similar"], "Cart-pole (target agent)"),
}


def returns_table(df: pd.DataFrame, agent: int = 0) -> pd.DataFrame:
    """Per experiment and episode: ``n`` trials, ``mean`` return and ``ci95`` half width of ``agent``."""
    return mean_table(df[df["agent"] == agent], ["experiment", "episode"], "return")


def totals(df: pd.DataFrame, agent: int = 0) -> pd.DataFrame:
    """Each trial's total return of ``agent`` over the learned episodes (``episode >= 1``).

    Returns a frame indexed by ``seed`` with one column per experiment (NaN where a seed did not run).
    """
    d = df[(df["agent"] == agent) & (df["episode"] >= 1)]
    return d.groupby(["seed", "experiment"])["return"].sum().unstack("experiment")


def paired_comparisons(df: pd.DataFrame, experiments: list[str], agent: int = 0) -> pd.DataFrame:
    """Every pair of ``experiments`` compared on the seeds both ran: total learned return of ``agent``.

    Columns: ``a``, ``b``, ``seeds`` (how many in common), ``mean_a``, ``mean_b``, ``a_higher`` (in how
    many of those seeds ``a``'s total is higher) and ``p`` (two-sided paired t-test; NaN for fewer
    than 2 seeds).
    """
    t = totals(df, agent)
    rows = []
    for i, a in enumerate(experiments):
        for b in experiments[i + 1 :]:
            if a not in t or b not in t:
                continue
            both = t[[a, b]].dropna()
            rows.append(
                {
                    "a": a,
                    "b": b,
                    "seeds": len(both),
                    "mean_a": both[a].mean(),
                    "mean_b": both[b].mean(),
                    "a_higher": int((both[a] > both[b]).sum()),
                    "p": paired(both[a], both[b]).p,
                }
            )
    return pd.DataFrame(rows, columns=["a", "b", "seeds", "mean_a", "mean_b", "a_higher", "p"])


def compare_sweeps(a: pd.DataFrame, b: pd.DataFrame, experiment: str, agent: int = 0) -> dict:
    """One experiment run two ways (e.g. two settings, or two code versions), paired by seed.

    ``a`` and ``b`` are collected result frames; only ``experiment``'s rows count, and only the seeds
    both hold. Returns ``seeds``, ``mean_a``, ``sd_a``, ``mean_b``, ``sd_b``, ``b_lower`` (in how many
    seeds ``b``'s total learned return is lower) and ``p`` (two-sided paired t-test; NaN for fewer
    than 2 seeds).

    Raises:
        ValueError: if ``experiment`` is missing from ``a`` or ``b``.
    """
    tot = []
    for name, df in (("a", a), ("b", b)):
        t = totals(df, agent)
        if experiment not in t:
            raise ValueError(f"{name} holds no {experiment!r} runs (it has: {', '.join(t.columns) or 'none'})")
        tot.append(t[experiment].dropna())
    both = pd.concat(tot, axis=1, keys=["a", "b"], join="inner")
    return {
        "seeds": len(both),
        "mean_a": both["a"].mean(),
        "sd_a": both["a"].std(ddof=1),
        "mean_b": both["b"].mean(),
        "sd_b": both["b"].std(ddof=1),
        "b_lower": int((both["b"] < both["a"]).sum()),
        "p": paired(both["a"], both["b"]).p,
    }


def save_figure(fig: Figure, path: Path) -> Path:
    """Draw ``fig`` to ``path`` (120 dpi, tight) and return ``path``."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    return path


def plot_returns(df: pd.DataFrame, experiments: list[str], path: Path, title: str) -> Path:
    table = returns_table(df)
    fig = Figure(figsize=(6.0, 4.0))
    ax = fig.add_subplot()
    for name in experiments:
        t = table[table["experiment"] == name].sort_values("episode")
        if t.empty:
            continue
        ax.plot(t["episode"], t["mean"], marker="o", label=f"{LABELS.get(name, name)} (n={t['n'].min()})")
        ax.fill_between(t["episode"], t["mean"] - t["ci95"], t["mean"] + t["ci95"], alpha=0.2)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("episode (0 = random)")
    ax.set_ylabel("return (sum of rewards)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return save_figure(fig, path)


def _final_correlations(corr: pd.DataFrame) -> pd.DataFrame:
    last = corr[corr["episode"] == corr.groupby(["seed", "mass_b"])["episode"].transform("max")]
    g = last.groupby("mass_b")["correlation"]
    return pd.DataFrame({"n": g.size(), "mean": g.mean(), "std": g.std(ddof=1)}).reset_index()  # std NaN for 1 trial


def plot_correlations(corr: pd.DataFrame, path: Path) -> Path:
    t = _final_correlations(corr)
    fig = Figure(figsize=(6.0, 4.0))
    ax = fig.add_subplot()
    ax.errorbar(t["mass_b"], t["mean"], yerr=t["std"], marker="o", capsize=4)
    ax.set_xlabel("pole mass of agent 1 (kg); agent 0: 1.0 kg")
    ax.set_ylabel("learned correlation C[0, 1]")
    ax.set_title(f"Learned correlations (last episode, n={t['n'].min()} trials)")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def _selection_summary(sel: pd.DataFrame) -> list[str]:
    """How clearly ``most_similar``'s choices stood out: the target's learned ``C[target, j]`` per
    candidate ``j``, and the margin of the most correlated agent over the next (per choice)."""
    g = sel.groupby("agent_b")["correlation"].agg(["mean", "min", "size"])
    cells = ", ".join(f"agent {a} {r['mean']:.3f} (min {r['min']:.3f})" for a, r in g.iterrows())
    top2 = sel.groupby(["seed", "episode"])["correlation"].apply(lambda c: c.nlargest(2).to_numpy())
    margin = np.array([t[0] - t[1] for t in top2 if len(t) == 2])
    out = [f"  learned C[target, j] at the choice, mean over {g['size'].max()} choices: {cells}"]
    if len(margin):
        out.append(f"  margin of the chosen agent over the next: mean {margin.mean():.3f}, min {margin.min():.3f}")
    return out


def summary(results: str | Path) -> str:
    """A text summary of the collected results (returns per experiment, correlations, most-similar choices)."""
    results = Path(results)
    lines = []
    for env, (_, experiments, title) in FIGURES.items():
        path = results / f"{env}.csv"
        if not path.exists():
            continue
        df = read_table(path, EPISODE_COLUMNS, episodes=True)
        t = returns_table(df)
        lines.append(f"{title}: mean return ± 95% CI over trials")
        wide = t.assign(cell=[format_mean_ci(m, c, sep="±") for m, c in zip(t["mean"], t["ci95"], strict=True)])
        wide = wide.pivot(index="experiment", columns="episode", values="cell")
        wide = wide.reindex(
            [e for e in experiments if e in wide.index] + [e for e in wide.index if e not in experiments]
        )
        wide.insert(0, "trials", t.groupby("experiment")["n"].min())
        lines.append(wide.to_string())
        tot = totals(df)
        cells = {e: format_values(tot[e], sep="±") for e in wide.index if e in tot}
        lines.append("total return over the learned episodes: " + ", ".join(f"{e} {c}" for e, c in cells.items()))
        pairs = paired_comparisons(df, list(wide.index))
        if len(pairs):
            lines.append("paired by seed (two-sided paired t-test on the totals):")
            for r in pairs.itertuples():
                lines.append(
                    f"  {r.a} vs {r.b}: {r.mean_a:.2f} vs {r.mean_b:.2f}, {r.a} higher in {r.a_higher} of "
                    f"{r.seeds} seeds, p = " + ("n/a" if math.isnan(r.p) else f"{r.p:.3f}")
                )
        if env == "cartpole" and (df["experiment"] == "most_similar").any():
            ms = df[(df["experiment"] == "most_similar") & (df["agent"] == 0) & (df["episode"] > 0)]
            rate = float((ms["shared_with"] == "1").mean()) if len(ms) else float("nan")
            lines.append(f"most_similar chose agent 1 in {rate:.0%} of {len(ms)} learned episodes (paper: 79%)")
            if (results / SELECTION_CSV).exists():
                lines += _selection_summary(read_table(results / SELECTION_CSV, SELECTION_COLUMNS))
        lines.append("")
    path = results / CORRELATIONS_CSV
    if path.exists():
        t = _final_correlations(read_table(path, CORRELATION_COLUMNS))
        lines.append("Learned C[0, 1] at the last episode, by agent 1's pole mass (mean, std over trials)")
        lines.append(t.to_string(index=False, na_rep="n/a"))
    return "\n".join(lines).rstrip() + "\n"


def make_figures(results: str | Path) -> list[Path]:
    """Draw the figures whose CSVs exist in ``results``; return their paths.

    Raises:
        RunDirectoryError: ``results`` holds none of the collected CSVs, or one of them cannot be
            read (before any figure is drawn).
    """
    results = Path(results)
    tables = {}  # every CSV is read and checked before any figure is drawn
    for env in FIGURES:
        path = results / f"{env}.csv"
        if path.exists():
            tables[env] = read_table(path, EPISODE_COLUMNS, episodes=True)
    if (results / CORRELATIONS_CSV).exists():
        tables["correlations"] = read_table(results / CORRELATIONS_CSV, CORRELATION_COLUMNS)
    if not tables:
        raise RunDirectoryError(f"no collected results in {results}: run scripts/collect.py first")
    out = []
    for env, (name, experiments, title) in FIGURES.items():
        if env in tables:
            out.append(plot_returns(tables[env], experiments, results / name, title))
    if "correlations" in tables:
        out.append(plot_correlations(tables["correlations"], results / "figure2_correlations.png"))
    return out
