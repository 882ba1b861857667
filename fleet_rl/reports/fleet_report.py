"""Results of the fleet experiment (``+experiment=fleet``): tables, figures and ``fleet_claims.md``.

:func:`fleet_report` reads every fleet run below a directory (one run per strategy, ``trials``
seeds each) and writes

* ``fleet_episodes.csv``: every member's rows of every run;
* ``fleet_returns.csv``: per strategy and episode, the fleet-mean return (the mean over members)
  over trials: ``n``, ``mean`` and the 95% CI half width ``ci95``;
* ``fleet_members.csv``: per strategy and member, the member's area under its return curve (its
  total return over the learned episodes) over trials;
* ``fleet_returns.png`` (fleet-mean return per episode, 95% CIs) and ``fleet_correlation.png``
  (the ``dependent`` strategy's learned ``[N, N]`` C at the last episode, mean over trials);
* ``fleet_claims.md``: the fleet experiment's targets, each measured and given a verdict by a stated
  rule, and a table of every strategy's fleet-mean area against ``independent``'s. Areas are
  taken over the learned episodes that every run has finished (:func:`common_episode`), and each
  claim's (and each row's of the table) over those its two strategies have both finished, so that
  a report of runs still in progress compares like with like and says which runs are behind:

  1. *sharing helps*: ``dependent``'s fleet-mean area under the return curve is higher than
     ``independent``'s with a two-sided paired t-test over trials, p < 0.05;
  2. *the guard protects*, for each guarded strategy (``guarded``, ``guarded_returns``): no
     member's area under it is lower than under ``independent`` with a paired t-test whose
     p-value, Holm-corrected over the members (every member tested, the dissimilar one
     included), is below 0.05; the uncorrected p-values are given beside;
  3. *scale in time* (from ``bench.py fleet --csv``): at N = 8 the wall time per member-episode is
     at most twice the single-agent run's;
  4. *scale in memory* (the same file): the peak memory above the single-agent run's grows at most
     linearly in N (least-squares slope of its logarithm against log N at most 1.1).

  Every comparison states the smallest difference that its trials could detect at 80% power
  (:func:`~fleet_rl.reports.stats.detectable_difference`, from the observed spread of the paired
  differences), and the report lists the code version(s) of every strategy's runs.

Arrivals (``fleet.arrival``): a member's area counts its own learned episodes, those after the
episode at which it joined (the ``arrived`` column); with ``newcomers``, the fleet-mean area is the
newcomers' mean (the members that joined with experience are left out of it, and tested per member
with the rest).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from omegaconf import OmegaConf

from fleet_rl import conf
from fleet_rl._files import atomic_write_text
from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.results import EPISODES_CSV, MATRICES_JSON, MEMBERS_CSV, STATUS_JSON
from fleet_rl.reports.claims import run_provenance
from fleet_rl.reports.plots import save_figure
from fleet_rl.reports.stats import ALPHA, ci95, format_p, format_values, holm, mean_table, paired, verdict

__all__ = [
    "STRATEGIES",
    "FLEET_CLAIMS_MD",
    "load_fleet_runs",
    "code_versions",
    "common_episode",
    "area_under_curve",
    "newcomers",
    "fleet_report",
]

# the strategies are the files of the ``strategy`` config group, by name; ``independent``, the
# baseline the others are compared with, first
STRATEGIES: tuple[str, ...] = tuple(
    sorted(
        conf.group("strategy"),
        key=lambda name: (name != "independent", name),
    )
)
GUARDS = tuple(s for s in STRATEGIES if s.startswith("guarded"))  # the strategies the guard claim is about
FLEET_CLAIMS_MD = "fleet_claims.md"
TIME_FACTOR = 2.0  # target: per member-episode at N = 8 at most this times the single-agent run's
MEMORY_SLOPE = 1.1  # "at most linear": log-log slope of the extra peak memory against N, with slack


def load_fleet_runs(root: str | Path) -> tuple[pd.DataFrame, list[dict], pd.DataFrame | None]:
    """``(rows, matrices, members)`` of every fleet run below ``root`` (``episodes.csv`` whose
    experiment is ``fleet``): every member's rows, the runs' correlation matrices (with their
    ``strategy``) and the members' parameters (``members.csv`` of the first run)."""
    frames, matrices, members = [], [], None
    for csv in sorted(Path(root).rglob("episodes.csv")):
        df = pd.read_csv(csv, dtype={"shared_with": "string"})
        if df.empty or "strategy" not in df or not (df["experiment"] == "fleet").all():
            continue
        frames.append(df)
        strategy = str(df["strategy"].iloc[0])
        if (csv.parent / MATRICES_JSON).exists():
            matrices += [{**m, "strategy": strategy} for m in json.loads((csv.parent / MATRICES_JSON).read_text())]
        if members is None and (csv.parent / MEMBERS_CSV).exists():
            members = pd.read_csv(csv.parent / MEMBERS_CSV)
    if not frames:
        raise RunDirectoryError(f"no fleet runs (episodes.csv of +experiment=fleet) below {root}")
    return pd.concat(frames, ignore_index=True), matrices, members


def code_versions(root: str | Path) -> dict[str, list[str]]:
    """The code versions that ran each strategy's runs below ``root`` (their ``status.json``'s
    ``code_versions``, :func:`~fleet_rl.reports.claims.run_provenance`), in first-seen order, by
    strategy; runs without a ``status.json`` are left out."""
    out: dict[str, list[str]] = {}
    for r in run_provenance(root).itertuples():
        df = pd.read_csv(Path(root) / r.run / EPISODES_CSV, nrows=1)
        if df.empty or "strategy" not in df or not (Path(root) / r.run / STATUS_JSON).exists():
            continue
        seen = out.setdefault(str(df["strategy"].iloc[0]), [])
        seen += [v for v in r.code_versions.split("|") if v not in seen and v != "unrecorded"]
    return out


def _versions_table(versions: dict[str, list[str]]) -> list[str]:
    lines = ["The code that ran each strategy (its runs' `status.json`):", ""]
    lines += ["| strategy | code version(s) |", "|---|---|"]
    order = [s for s in STRATEGIES if s in versions] + [s for s in versions if s not in STRATEGIES]
    lines += [f"| {s} | {', '.join(f'`{v}`' for v in versions[s]) or 'not recorded'} |" for s in order]
    every = {v for vs in versions.values() for v in vs}
    lines += [
        "",
        "Every strategy ran one code version." if len(every) == 1 else "The strategies ran different code versions.",
    ]
    return lines


def common_episode(df: pd.DataFrame) -> int:
    """The last episode that every strategy's every trial and member has finished: the areas of
    unfinished runs are compared over episodes ``1 ... common_episode(df)`` only."""
    return int(df.groupby(["strategy", "seed", "agent"])["episode"].max().min())


def area_under_curve(df: pd.DataFrame, last: int | None = None) -> pd.DataFrame:
    """Each trial's and member's total return over its learned episodes up to episode ``last``
    (default: all of them), those after the episode at which it joined (``arrived``, 0 without
    arrivals): ``[strategy, seed, agent, auc]``."""
    arrived = df["arrived"].fillna(0) if "arrived" in df else 0  # runs without arrivals: all at 0
    last = df["episode"].max() if last is None else last
    learned = df[(df["episode"] > arrived) & (df["episode"] <= last)]
    return learned.groupby(["strategy", "seed", "agent"])["return"].sum().rename("auc").reset_index()


def newcomers(df: pd.DataFrame) -> list[int]:
    """The members whose learning the fleet-mean area measures: all, or with ``arrival=newcomers``
    those that joined without experience."""
    if "experienced" not in df:
        return sorted(int(a) for a in df["agent"].unique())
    experienced = df["experienced"].fillna(False).astype(bool)  # runs without arrivals: none
    return sorted(int(a) for a in df.loc[~experienced, "agent"].unique())


def _summary(values: pd.Series) -> dict:
    return {"n": int(values.size), "mean": float(values.mean()), "ci95": ci95(values)}


def _pair_areas(df: pd.DataFrame, a: str, b: str) -> tuple[pd.DataFrame, int, str | None]:
    """``(areas [strategy, seed, agent, auc], last, why_not)`` of strategies ``a`` and ``b`` over the
    learned episodes ``1 ... last`` both have finished; ``why_not`` says why there are none."""
    ran = set(df["strategy"])
    if not {a, b} <= ran:
        return pd.DataFrame(columns=["strategy", "seed", "agent", "auc"]), 0, "not run"
    pair = df[df["strategy"].isin([a, b])]
    last = common_episode(pair)
    if last < 1:
        return pd.DataFrame(columns=["strategy", "seed", "agent", "auc"]), 0, "no learned episode finished by both yet"
    return area_under_curve(pair, last), last, None


def _fleet_pair(df: pd.DataFrame, a: str, b: str):
    """The fleet-mean areas of strategies ``a`` and ``b`` over the learned episodes both have finished:
    ``(last, pairs, mean a - b, paired p, a's areas, b's areas, None)``, or ``(..., why_not)``."""
    auc, last, why_not = _pair_areas(df, a, b)
    if why_not:
        return 0, None, None, None, why_not
    fleet_auc = _fleet_mean(auc, df)
    r = paired(fleet_auc[a], fleet_auc[b])
    return last, r, fleet_auc[a].dropna(), fleet_auc[b].dropna(), None


def _arrival_text(df: pd.DataFrame) -> str:
    """How the members joined, from the rows' ``arrived`` and ``experienced`` columns."""
    if "experienced" in df and df["experienced"].fillna(False).astype(bool).any():
        new = newcomers(df)
        return f"newcomers {', '.join(map(str, new))} joining experienced members (the areas are the newcomers')"
    if "arrived" in df and (df["arrived"] > 0).any():
        return "joining one after another (each member's area over its own learned episodes)"
    return "learning at once"


def _fleet_mean(auc: pd.DataFrame, df: pd.DataFrame) -> pd.DataFrame:
    """The fleet-mean area (the mean over the measured members, :func:`newcomers`): ``[seed, strategy]``."""
    measured = auc[auc["agent"].isin(newcomers(df))]
    return measured.groupby(["strategy", "seed"])["auc"].mean().unstack("strategy")


def _detectable(r) -> str:
    d = r.detectable
    return "n/a" if math.isnan(d) else f"{d:.2f}"


def _claim_sharing(df: pd.DataFrame, final: int) -> str:
    rule = "sharing helps: dependent > independent (fleet-mean area, paired p < 0.05)"
    last, r, dep, ind, why_not = _fleet_pair(df, "dependent", "independent")
    if why_not:
        return f"| {rule} | {why_not} | not measured |"
    ours = (
        f"fleet-mean area over learned episodes 1–{last} ({r.n} trials): "
        f"dependent {format_values(dep)}, "
        f"independent {format_values(ind)}; difference {r.mean_diff:.2f} "
        f"(paired p = {format_p(r.p)}; detectable at 80% power: {_detectable(r)})"
    )
    return f"| {rule} | {ours} | {verdict(r.greater, last < final)} |"


def _claim_guard(df: pd.DataFrame, members: pd.DataFrame | None, final: int, guard: str = "guarded") -> str:
    rule = f"the guard protects: no member significantly worse under {guard} than independent"
    auc, last, why_not = _pair_areas(df, guard, "independent")
    if why_not:
        return f"| {rule} | {why_not} | not measured |"
    tests = {}
    for agent, part in auc.groupby("agent"):
        t = part.pivot(index="seed", columns="strategy", values="auc")
        tests[int(agent)] = paired(t[guard], t["independent"])
    adjusted = dict(zip(tests, holm([r.p for r in tests.values()]), strict=True))
    parts, worse = [], []
    for agent, r in tests.items():
        if r.n >= 2 and r.mean_diff < 0 and adjusted[agent] < ALPHA:
            worse.append(agent)
        parts.append(
            f"{agent}: {r.mean_diff:+.2f} (p = {format_p(r.p)}, Holm {format_p(adjusted[agent])}; "
            f"detectable {_detectable(r)})"
        )
    name = ""
    if members is not None and "actuation" in members:
        odd = members.index[members["actuation"].fillna(1.0) != 1.0].tolist()
        name = f"; member {', '.join(map(str, odd))} is the dissimilar one" if odd else ""
    ours = (
        f"{guard} − independent area over learned episodes 1–{last} per member: {'; '.join(parts)}{name}; "
        f"significantly worse after Holm's correction over {len(tests)} members: {worse or 'none'}"
    )
    return f"| {rule} | {ours} | {verdict(not worse, last < final)} |"


def _against_independent(df: pd.DataFrame, studied: Sequence[str] = STRATEGIES) -> list[str]:
    """A table: each studied strategy's fleet-mean area against ``independent``'s, paired over
    trials, over the learned episodes the two have both finished (a run still behind does not hold
    the others back)."""
    lines = [
        "| strategy | learned episodes | trials | fleet-mean area | independent | difference (paired p) "
        "| detectable at 80% power |",
        "|---|---|---|---|---|---|---|",
    ]
    for strategy in (s for s in studied if s != "independent"):
        last, r, ours, ind, why_not = _fleet_pair(df, strategy, "independent")
        if why_not:
            lines.append(f"| {strategy} | {why_not} | | | | | |")
            continue
        lines.append(
            f"| {strategy} | 1–{last} | {r.n} | {format_values(ours)} "
            f"| {format_values(ind)} "
            f"| {r.mean_diff:+.2f} ({format_p(r.p)}) | {_detectable(r)} |"
        )
    return lines


def _claims_scale(bench: pd.DataFrame | None) -> list[str]:
    time_rule = f"scale in time: per member-episode at N = 8 ≤ {TIME_FACTOR:g}× the single-agent run's"
    memory_rule = "scale in memory: peak memory grows at most linearly in N (log-log slope ≤ 1.1)"
    if bench is None or bench.empty:
        return [f"| {time_rule} | not measured | not measured |", f"| {memory_rule} | not measured | not measured |"]
    rows = []
    eight = bench[bench["size"] == 8]
    parts = [f"{r.strategy} {r.ratio_to_single:.2f}×" for r in eight.itertuples()]
    ok = bool((eight["ratio_to_single"] <= TIME_FACTOR).all()) if len(eight) else None
    rows.append(f"| {time_rule} | {', '.join(parts) or 'N = 8 not in the benchmark'} | {verdict(ok)} |")
    slopes = []
    for strategy, part in bench.groupby("strategy", sort=False):
        extra = part["peak_mib"] - part["single_peak_mib"]
        ok_rows = part[extra > 0]
        if len(ok_rows) >= 2:
            slope = float(np.polyfit(np.log(ok_rows["size"]), np.log(extra[extra > 0]), 1)[0])
            slopes.append((strategy, slope))
    text = ", ".join(f"{s} slope {v:.2f}" for s, v in slopes) or "too few sizes"
    outcome = verdict(all(v <= MEMORY_SLOPE for _, v in slopes) if slopes else None)
    rows.append(f"| {memory_rule} | {text} | {outcome} |")
    return rows


def _planned_episodes(root: str | Path) -> int:
    """The most learned episodes any run below ``root`` is configured for (its ``.hydra/config.yaml``)."""
    planned = [int(OmegaConf.load(c).get("episodes", 0)) for c in Path(root).rglob(".hydra/config.yaml") if c.is_file()]
    return max(planned, default=0)


def _studied(df: pd.DataFrame, strategies: Sequence[str] | None) -> tuple[str, ...]:
    """The strategies the report covers: ``strategies`` (``None``: every one) and any other that has
    a run below the root, in :data:`STRATEGIES`' order."""
    wanted = set(STRATEGIES if strategies is None else strategies) | set(df["strategy"])
    return tuple(s for s in STRATEGIES if s in wanted) + tuple(sorted(wanted - set(STRATEGIES)))


def _unfinished(df: pd.DataFrame, last: int, final: int, studied: Sequence[str] = STRATEGIES) -> str | None:
    """The report's line on runs short of episode ``final`` and studied strategies with no run;
    ``None`` if neither."""
    reached = df.groupby(["strategy", "seed", "agent"])["episode"].max().groupby("strategy").min()
    order = [s for s in STRATEGIES if s in reached.index] + [s for s in reached.index if s not in STRATEGIES]
    behind = ", ".join(f"{s} at episode {int(reached[s])}" for s in order if reached[s] < final)
    missing = [s for s in studied if s not in reached.index]
    if not behind and not missing:
        return None
    not_started = f"not started: {', '.join(missing)}." if missing else ""
    if not behind:
        return f"**Not finished**: every run present reached episode {final}; {not_started}"
    covered = f"learned episodes 1–{last} only" if last >= 1 else "no learned episode yet"
    return (
        f"**Not finished**: the runs go to episode {final}; short of it: {behind}"
        + (f"; {not_started} " if missing else ". ")
        + "The fleet-mean areas above cover "
        f"{covered}; each claim covers the learned episodes its two strategies have both finished, and its "
        "verdict is marked *so far* until they reach the last."
    )


def _plot_returns(table: pd.DataFrame, path: Path, title: str) -> Path:
    fig = Figure(figsize=(6.5, 4.0))
    ax = fig.add_subplot()
    for strategy in [s for s in STRATEGIES if s in set(table["strategy"])]:
        t = table[table["strategy"] == strategy].sort_values("episode")
        ax.plot(t["episode"], t["mean"], marker="o", label=f"{strategy} (n={t['n'].min()})")
        ax.fill_between(t["episode"], t["mean"] - t["ci95"], t["mean"] + t["ci95"], alpha=0.15)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("episode (0 = random)")
    ax.set_ylabel("fleet-mean return (mean over members)")
    ax.set_title(f"{title} (95% CI over trials)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend()
    return save_figure(fig, path)


def _plot_correlation(matrices: list[dict], path: Path) -> Path | None:
    plans = [m for m in matrices if m["strategy"] == "dependent" and m["role"] == "plan"]
    if not plans:
        return None
    last = max(m["episode"] for m in plans)
    c = np.mean([np.asarray(m["correlation"]) for m in plans if m["episode"] == last], axis=0)
    fig = Figure(figsize=(5.6, 4.6))
    ax = fig.add_subplot()
    # The learned correlations of similar members lie close to 1, so the colour scale spans the
    # matrix's own range, and each cell of a fleet small enough to read carries its value.
    low = min(float(c.min()), 0.99)
    im = ax.imshow(c, vmin=low, vmax=1.0, cmap="viridis")
    fig.colorbar(im, ax=ax, label="learned correlation")
    if len(c) <= 12:
        for (i, j), value in np.ndenumerate(c):
            shade = "black" if value > (low + 1.0) / 2 else "white"
            ax.text(j, i, f"{value:.3f}", ha="center", va="center", fontsize=7, color=shade)
    ax.set_xlabel("member")
    ax.set_ylabel("member")
    ax.set_title(f"dependent: C at episode {last} (mean over trials)")
    return save_figure(fig, path)


def fleet_report(
    root: str | Path,
    out: str | Path | None = None,
    bench_csv: str | Path | None = None,
    strategies: Sequence[str] | None = None,
) -> Path:
    """Write the fleet results of the runs below ``root`` into ``out`` (default ``root``); return
    the path of ``fleet_claims.md``. ``bench_csv``: ``bench.py fleet --csv`` output, for the scale
    claims. ``strategies``: those the study runs (default every one); one of them with no run is
    reported as not started, and the guard claims and the table cover these and any other found."""
    out = Path(out or root)
    out.mkdir(parents=True, exist_ok=True)
    df, matrices, members = load_fleet_runs(root)
    atomic_write_text(out / "fleet_episodes.csv", df.to_csv(index=False))
    measured = df[df["agent"].isin(newcomers(df))]  # the members the areas measure
    fleet_mean = measured.groupby(["strategy", "seed", "episode"])["return"].mean().rename("fleet_mean").reset_index()
    table = mean_table(fleet_mean, ["strategy", "episode"], "fleet_mean")
    atomic_write_text(out / "fleet_returns.csv", table.to_csv(index=False))
    last, final = common_episode(df), max(int(df["episode"].max()), _planned_episodes(root))
    auc = area_under_curve(df, last)
    per_member = auc.groupby(["strategy", "agent"])["auc"].apply(lambda v: pd.Series(_summary(v))).unstack()
    atomic_write_text(out / "fleet_members.csv", per_member.reset_index().to_csv(index=False))
    size = int(df["agent"].max()) + 1
    _plot_returns(table, out / "fleet_returns.png", f"{df['env'].iloc[0]} fleet of {size}, {_arrival_text(df)}")
    _plot_correlation(matrices, out / "fleet_correlation.png")

    fleet_auc = _fleet_mean(auc, df)
    bench = pd.read_csv(bench_csv) if bench_csv is not None and Path(bench_csv).exists() else None
    area = ", ".join(f"{s} {format_values(fleet_auc[s])}" for s in STRATEGIES if s in fleet_auc)
    studied = _studied(df, strategies)
    unfinished = _unfinished(df, last, final, studied)
    lines = [
        f"# The fleet experiment: {size} {df['env'].iloc[0]} members, {_arrival_text(df)}",
        "",
        "Generated by `fleet_rl.reports.fleet_report` from the runs' CSVs; not edited by hand. Rules: the module's",
        "docstring. Area = a member's total return over the learned episodes; fleet-mean area = its mean over members.",
        "",
        f"Fleet-mean area over learned episodes 1–{last} (mean ± 95% CI over trials): {area}."
        if last >= 1
        else "No learned episode is finished by every run yet.",
        *([] if unfinished is None else ["", unfinished]),
        "",
        "| target | ours | verdict |",
        "|---|---|---|",
        _claim_sharing(df, final),
        *(_claim_guard(df, members, final, guard) for guard in GUARDS if guard in studied),
        *_claims_scale(bench),
        "",
        "Each strategy against `independent` (fleet-mean area, mean ± 95% CI over trials; two-sided paired t-test):",
        "",
        *_against_independent(df, studied),
        "",
        *_versions_table(code_versions(root)),
        "",
    ]
    claims = out / FLEET_CLAIMS_MD
    atomic_write_text(claims, "\n".join(lines))
    return claims
