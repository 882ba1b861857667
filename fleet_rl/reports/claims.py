"""The paper's claims checked against collected results: the generated ``claims.md``.

Each claim of the paper (Figures 1-3) is stated in the paper's words, measured on the collected
CSVs (:mod:`fleet_rl.reports.collect`) with a 95% confidence interval or a paired test over trials,
and given a verdict by a rule that the report itself states. The report also says which code
version(s) and configurations produced the runs (their ``status.json``), how long each experiment
ran (the reproduction's record, when given), and in how many trials agent 0 swung the pendulum up
and held it at the last episode (from the runs' checkpointed samples).

The rules:

1. *Upper bound >= dependent GPs > naive, "significantly"* (Figure 1): dependent GPs > naive when
   their mean total return over the learned episodes is higher with a two-sided paired t-test
   p < 0.05; upper bound >= dependent GPs when its mean total is not lower with p < 0.05.
2. *C[0, 1] falls as agent 1's pole mass moves away from 1.0 kg but stays high* (Figure 2): falls
   when the Spearman correlation between ``|m - 1.0|`` and the last episode's C[0, 1] over all
   trials is negative with p < 0.05; stays high when every mass's mean C[0, 1] is >= 0.9.
3. *The most similar agent is detected 79% of the time* (Figure 3): holds when the share of
   learned episodes in which ``most_similar`` chose agent 1 is at least 79%, or its 95% (Wilson)
   interval contains 79%.
4. *Dependent GPs learn faster than target-only, all agents slowest* (Figure 3): faster when
   ``most_similar``'s mean total is higher than ``target_only``'s with paired p < 0.05; slowest
   when ``all_agents``' mean total is lower than each of the other two's with paired p < 0.05.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
from scipy import stats

from fleet_rl.errors import RunDirectoryError
from fleet_rl.experiments.checkpoint import CHECKPOINT, load_samples
from fleet_rl.experiments.results import CORRELATIONS_CSV, EPISODES_CSV, STATUS_JSON, read_episodes
from fleet_rl.reports.collect import _check_unique, _read_json
from fleet_rl.reports.plots import totals
from fleet_rl.reports.stats import ALPHA, POWER, format_p, format_values, paired, verdict, wilson

__all__ = ["ALPHA", "HIGH_CORRELATION", "PAPER_DETECTION", "claims_report", "run_provenance"]

FIGURE3 = ("target_only", "most_similar", "all_agents")  # the experiments of claim 4
HIGH_CORRELATION = 0.9  # "stays high": every mass's mean C[0, 1] at least this
PAPER_DETECTION = 0.79  # the paper's share of episodes in which the most similar agent was chosen


def _claim1(df: pd.DataFrame, held: dict[str, str]) -> list[str]:
    t = totals(df)
    need = ["upper_bound", "naive", "dependent_gp"]
    if not all(e in t for e in need):
        return ['| (1) Figure 1: upper bound ≥ dependent GPs > naive, "significantly" | not run | — |']
    dn, ud = paired(t["dependent_gp"], t["naive"]), paired(t["upper_bound"], t["dependent_gp"])
    last = int(df["episode"].max())
    final = df[(df["agent"] == 0) & (df["episode"] == last)]
    at_last = final.pivot(index="seed", columns="experiment", values="return")
    gap = (at_last["dependent_gp"] - at_last["naive"]).dropna()
    ours = (
        f"total return, learned episodes 1–{last} (mean ± 95% CI, {dn.n} trials): upper bound "
        f"{format_values(t['upper_bound'])}, dependent GPs {format_values(dn.a)}, naive {format_values(dn.b)}; "
        f"dependent > naive in {dn.higher} of {dn.n} trials (paired p = {format_p(dn.p)}); upper bound > "
        f"dependent in {ud.higher} of {ud.n} (p = {format_p(ud.p)}); dependent − naive at episode {last}: "
        f"{format_values(gap)}"
    )
    if held:
        ours += "; swung up and held at episode " + f"{last}: " + ", ".join(f"{e} {h}" for e, h in held.items())
    outcome = verdict([dn.greater, not ud.b.empty and not ud.lower])
    return [f'| (1) Figure 1: upper bound ≥ dependent GPs > naive, "significantly" | {ours} | {outcome} |']


def _claim2(corr: pd.DataFrame | None) -> list[str]:
    head = "| (2) Figure 2: C[0, 1] decreases as agent 1's pole mass moves away from 1.0 kg, but stays high |"
    if corr is None or corr.empty:
        return [f"{head} not run | — |"]
    last = corr[corr["episode"] == corr.groupby(["seed", "mass_b"])["episode"].transform("max")]
    g = last.groupby("mass_b")["correlation"]
    cells = ", ".join(f"{m:g} kg {v.mean():.3f} ± {v.std(ddof=1):.3f}" for m, v in g)
    rho, p = stats.spearmanr((last["mass_b"] - 1.0).abs(), last["correlation"])
    falls = bool(rho < 0 and p < ALPHA)
    high = bool(g.mean().min() >= HIGH_CORRELATION)
    ours = (
        f"C[0, 1] at the last episode (mean ± std over {g.size().min()} trials): {cells}; Spearman ρ between "
        f"\\|m − 1.0\\| and C[0, 1]: {rho:.2f} (p = {format_p(float(p))}); lowest mean {g.mean().min():.3f} "
        f"(high: ≥ {HIGH_CORRELATION})"
    )
    return [f"{head} {ours} | {verdict([falls, high])} |"]


def _claim3(df: pd.DataFrame) -> list[str]:
    head = '| (3) Figure 3: "the target is able to detect the most similar agent 79% of the time" |'
    ms = df[(df["experiment"] == "most_similar") & (df["agent"] == 0) & (df["episode"] > 0)]
    if ms.empty:
        return [f"{head} not run | — |"]
    k, n = int((ms["shared_with"] == "1").sum()), len(ms)
    lo, hi = wilson(k, n)
    holds = k / n >= PAPER_DETECTION or lo <= PAPER_DETECTION <= hi
    ours = f"agent 1 chosen in {k} of {n} learned episodes ({k / n:.0%}; 95% CI {lo:.0%}–{hi:.0%})"
    return [f"{head} {ours} | {verdict([holds])} |"]


def _claim4(df: pd.DataFrame, all_trials: bool = False) -> list[str]:
    """Claim 4's row for the Figure 3 trials in ``df`` (episode rows); ``all_trials``: the row of
    the second verdict, on the reproduction's trials and the further ones, named so in its head."""
    head = "| (4) Figure 3: dependent GPs (most similar agent) learn faster than target-only; all agents slowest"
    t = totals(df)
    if not all(e in t for e in FIGURE3):
        return [f"{head}{', on all trials' if all_trials else ''} | not run | — |"]
    mt, am = paired(t["most_similar"], t["target_only"]), paired(t["all_agents"], t["most_similar"])
    head += f", on all {mt.n} trials |" if all_trials else " |"
    at = paired(t["all_agents"], t["target_only"])
    last = int(df["episode"].max())
    ours = (
        f"total return, learned episodes 1–{last} (mean ± 95% CI, {mt.n} trials): most similar "
        f"{format_values(mt.a)}, target-only {format_values(mt.b)}, all agents {format_values(am.a)}; most similar > "
        f"target-only in {mt.higher} of {mt.n} trials (paired p = {format_p(mt.p)}; the difference these "
        f"trials detect at {POWER:.0%} power: {mt.detectable:.1f}); all agents below most "
        f"similar in {am.n - am.higher} (p = {format_p(am.p)}), below target-only in {at.n - at.higher} "
        f"(p = {format_p(at.p)})"
    )
    return [f"{head} {ours} | {verdict([mt.greater, am.lower and at.lower])} |"]


def run_provenance(runs_root: str | Path) -> pd.DataFrame:
    """One row per run directory below ``runs_root``: ``run`` (its path relative to the root),
    ``finished``, ``config_hash`` and ``code_versions`` (``"|"``-joined, in the order they ran)."""
    root = Path(runs_root)
    rows = []
    for csv in sorted(root.rglob(EPISODES_CSV)):
        status = csv.parent / STATUS_JSON
        info = json.loads(status.read_text()) if status.exists() else {}
        rows.append(
            {
                "run": str(csv.parent.relative_to(root)),
                "finished": bool(info.get("finished", False)),
                "config_hash": info.get("config_hash", ""),
                "code_versions": "|".join(info.get("code_versions", [])) or "unrecorded",
            }
        )
    return pd.DataFrame(rows, columns=["run", "finished", "config_hash", "code_versions"])


def _held_at_last(runs_root: Path) -> dict[str, str]:
    """Per Figure 1 experiment: in how many finished trials agent 0 held the pole at the last episode."""
    out = {}
    for csv in sorted(runs_root.rglob(EPISODES_CSV)):
        run = csv.parent
        if not (run / CHECKPOINT).exists():
            continue
        rows = pd.read_csv(csv)
        name = str(rows["experiment"].iloc[0]) if len(rows) else ""
        if name not in ("upper_bound", "naive", "dependent_gp"):
            continue
        samples = load_samples(run)
        if samples:
            held = sum(bool(s["episodes"][0][-1].held()) for s in samples)
            out[name] = f"{held} of {len(samples)}"
    return out


def _figure_finished(experiments: list[str], prov: pd.DataFrame) -> bool:
    """Whether every experiment of a figure has runs below the root, all of them finished."""
    for name in experiments:
        runs = prov[prov["run"].map(lambda r, name=name: Path(r).parts[0] == name)]
        if runs.empty or not runs["finished"].all():
            return False
    return True


def _record(path: Path) -> dict:
    """A reproduction's record (``reproduction.json``), ``{}`` where there is none.

    Raises:
        RunDirectoryError: the file is not a JSON object (naming it).
    """
    return _read_json(path, dict) if path.exists() else {}


def _last_episode(rows: pd.DataFrame) -> set[int]:
    """The last episodes that the trials of ``rows`` reached (one value where they all ran alike)."""
    return set(rows.groupby(["experiment", "seed"])["episode"].max().astype(int)) if len(rows) else set()


def _more_trials(cart: pd.DataFrame, more: list[Path]) -> pd.DataFrame:
    """Figure 3's episode rows (:data:`~fleet_rl.experiments.results.EPISODE_COLUMNS`, the
    experiments of :data:`FIGURE3` only) of ``cart`` and of every ``more`` directory's collected
    ``cartpole.csv``, which hold other seeds of the same experiments.

    Raises:
        RunDirectoryError: a directory without ``cartpole.csv`` or without Figure 3 rows in it; a
            seed that two of them ran; trials that ran another number of learned episodes.
    """
    frames = [cart[cart["experiment"].isin(FIGURE3)]]
    for d in more:
        if not (d / "cartpole.csv").exists():
            raise RunDirectoryError(f"{d} holds no cartpole.csv: it has no Figure 3 runs to add")
        rows = read_episodes(d / "cartpole.csv")
        rows = rows[rows["experiment"].isin(FIGURE3)]
        if rows.empty:
            raise RunDirectoryError(f"{d}/cartpole.csv holds no Figure 3 trials ({', '.join(FIGURE3)})")
        if _last_episode(frames[0]) and _last_episode(rows) != _last_episode(frames[0]):
            raise RunDirectoryError(
                f"{d}'s trials end at learned episode(s) {sorted(_last_episode(rows))}, the "
                f"reproduction's at {sorted(_last_episode(frames[0]))}: only like trials are judged together"
            )
        frames.append(rows)
    df = pd.concat(frames, ignore_index=True)
    why = "the added trials repeat a seed; each directory must hold other seeds than the reproduction's"
    _check_unique(df, ["experiment", "seed", "agent", "episode"], "Figure 3's trials", why)
    return df


def claims_report(
    results: str | Path,
    runs_root: str | Path,
    record: dict | None = None,
    finished_only: bool = False,
    more: list[str | Path] | None = None,
) -> str:
    """The text of ``claims.md`` for the collected CSVs in ``results`` and the runs below ``runs_root``.

    Args:
        results: the directory holding ``pendulum.csv``, ``cartpole.csv`` and ``correlations.csv``.
        runs_root: the directory holding the run directories (their ``status.json`` and checkpoints).
        record: the reproduction's record (``{"figures": {name: {"experiments": [...],
            "wall_seconds": s}}, "command": ...}``), or ``None``. A figure's optional ``"note"``
            (e.g. time that ran but was not recorded) is printed under the table.
        finished_only: the CSVs were collected from the finished runs only (the report says that
            the unfinished ones are left out, not included).
        more: directories of further Figure 3 trials (other seeds of the same experiments, each
            with its collected ``cartpole.csv`` and its ``runs/``): claim 4 is then judged a second
            time, on every trial, and their runs join the provenance.

    Raises:
        RunDirectoryError: a ``more`` directory without ``cartpole.csv``, or with seeds that the
            reproduction's runs (or another's) also ran.
    """
    results, runs_root = Path(results), Path(runs_root)
    more = [Path(d) for d in more or []]
    pend = read_episodes(results / "pendulum.csv") if (results / "pendulum.csv").exists() else None
    cart = read_episodes(results / "cartpole.csv") if (results / "cartpole.csv").exists() else None
    corr = pd.read_csv(results / CORRELATIONS_CSV) if (results / CORRELATIONS_CSV).exists() else None
    prov = run_provenance(runs_root)
    for d in more:
        extra = run_provenance(d / "runs")
        extra["run"] = [f"{d.name}/{r}" for r in extra["run"]]
        prov = pd.concat([prov, extra], ignore_index=True).astype({"finished": bool})
    versions = sorted({v for vs in prov["code_versions"] for v in vs.split("|")})
    lines = [
        "# The paper's claims against this reproduction",
        "",
        "Generated by `scripts/reproduce.py` from the collected CSVs beside this file; do not edit by hand.",
        "",
    ]
    if len(versions) == 1:
        lines.append(f"Produced by one code version: `{versions[0]}`.")
    else:
        lines.append(
            f"**Not one code version**: the runs were produced by {len(versions)}: "
            + ", ".join(f"`{v}`" for v in versions)
            + "."
        )
    unfinished = prov[~prov["finished"]]["run"].tolist()
    if unfinished:
        how = "left out until they finish" if finished_only else "their rows so far are included"
        lines.append(f"**Unfinished runs** ({how}): {', '.join(unfinished)}.")
    lines += [
        "",
        "| the paper | ours | verdict |",
        "|---|---|---|",
    ]
    empty = pd.DataFrame(columns=["experiment", "agent", "episode", "seed", "return", "shared_with"])
    lines += _claim1(pend if pend is not None else empty, _held_at_last(runs_root))
    lines += _claim2(corr)
    lines += _claim3(cart if cart is not None else empty)
    lines += _claim4(cart if cart is not None else empty)
    if more:
        lines += _claim4(_more_trials(cart if cart is not None else empty, more), all_trials=True)
    lines += [
        "",
        f"Rules (significance level {ALPHA}): (1) dependent > naive when the mean total is higher with a "
        "two-sided paired t-test p < 0.05, upper bound ≥ dependent when its mean total is not lower with "
        f"p < 0.05; (2) falls when the Spearman ρ is negative with p < 0.05, high when every mass's mean is "
        f"≥ {HIGH_CORRELATION}; (3) holds when the share is ≥ {PAPER_DETECTION:.0%} or its interval contains it; "
        "(4) faster and slowest by paired t-tests with p < 0.05, and the detectable difference is the true mean "
        f"difference that a paired test over those trials finds with probability {POWER:.0%}, given the "
        "differences' observed spread. **holds**: every part holds; "
        "**partly holds**: some do.",
    ]
    if record:
        lines += ["", "## How it ran", "", f"`{record.get('command', 'python scripts/reproduce.py')}`", ""]
        lines += ["| figure | experiments | wall time |", "|---|---|---|"]
        for name, r in record.get("figures", {}).items():
            done = "" if _figure_finished(r["experiments"], prov) else " so far (not finished)"
            lines.append(f"| {name} | {', '.join(r['experiments'])} | {r['wall_seconds'] / 60:.1f} min{done} |")
        total = sum(r["wall_seconds"] for r in record.get("figures", {}).values())
        lines += [
            "",
            f"{total / 60:.1f} min in all. A figure's experiments ran {record.get('jobs', 1)} at a time, one "
            "thread each; its wall time is summed over the invocations that ran it (a resumed run adds the rest).",
        ]
        for name, r in record.get("figures", {}).items():
            if r.get("note"):
                lines += ["", f"{name}: {r['note']}"]
    for d in more:
        extra = _record(d / "reproduction.json")
        seconds = sum(r.get("wall_seconds", 0.0) for r in extra.get("figures", {}).values())
        ran = f"`{extra.get('command', '')}`, {seconds / 60:.1f} min" if extra else "no record of how it ran"
        lines += ["", f"Further trials of Figure 3 in `{d.name}`: {ran}."]
    lines += ["", "## Runs", "", "| run | finished | config hash | code version(s) |", "|---|---|---|---|"]
    lines += [f"| `{r.run}` | {r.finished} | `{r.config_hash[:12]}` | `{r.code_versions}` |" for r in prov.itertuples()]
    lines.append("")
    return "\n".join(lines)
