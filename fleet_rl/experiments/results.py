"""Result files of a run: ``episodes.csv``, ``correlations.csv``, the learned C matrices.

Every file is written atomically (:mod:`fleet_rl._files`), so a reader (or a killed run) never
sees a half-written file.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from fleet_rl._files import atomic_write_text

__all__ = [
    "MEMBERS_CSV",
    "EPISODE_COLUMNS",
    "SWEEP_COLUMNS",
    "CORRELATION_COLUMNS",
    "SELECTION_COLUMNS",
    "EPISODES_CSV",
    "CORRELATIONS_CSV",
    "MATRICES_JSON",
    "SELECTION_CSV",
    "STATUS_JSON",
    "read_table",
    "read_episodes",
    "write_csv",
    "write_json",
    "write_results",
]

EPISODE_COLUMNS = [
    "experiment",
    "env",
    "seed",
    "agent",
    "episode",
    "return",
    "predicted_return",
    "n_train",
    "shared_with",
    "correlation",
    "fit_seconds",
    "policy_seconds",
]
SWEEP_COLUMNS = ["mass_b"]  # appended to EPISODE_COLUMNS by a sweep (correlation_sweep)
CORRELATION_COLUMNS = ["seed", "episode", "agent_a", "agent_b", "mass_b", "correlation"]
# most_similar's choice: the target's (agent_a's) learned correlation with each candidate agent_b
SELECTION_COLUMNS = ["seed", "episode", "agent_a", "agent_b", "correlation"]

EPISODES_CSV = "episodes.csv"
CORRELATIONS_CSV = "correlations.csv"
MATRICES_JSON = "correlation_matrices.json"
SELECTION_CSV = "selection.csv"
MEMBERS_CSV = "members.csv"  # a fleet experiment's members: agent and environment parameters
STATUS_JSON = "status.json"


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_csv(path: str | os.PathLike, rows: list[dict], columns: list[str]) -> None:
    """Write ``rows`` (dicts; missing keys and ``None`` as empty cells) with the header ``columns``."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    atomic_write_text(path, buf.getvalue())


def read_episodes(*paths: str | os.PathLike):
    """The episode rows of ``episodes.csv`` files or collected CSVs, concatenated (a pandas
    ``DataFrame``). ``shared_with`` is read as text (``"1"``, ``"1|2|3|4"`` or missing), not as a number."""
    import pandas as pd

    return pd.concat([pd.read_csv(p, dtype={"shared_with": str}) for p in paths], ignore_index=True)


def unreadable(path: str | os.PathLike, err: BaseException):
    """The one-line :class:`~fleet_rl.errors.RunDirectoryError` for a result file that ``err`` kept from being read."""
    from fleet_rl.errors import RunDirectoryError

    reason = " ".join(str(err).split())[:160] or type(err).__name__
    return RunDirectoryError(f"{path} cannot be read ({reason})")


def read_table(path: str | os.PathLike, columns: list[str], episodes: bool = False):
    """The rows of the CSV ``path`` (a pandas ``DataFrame``; :func:`read_episodes` if ``episodes``),
    checked to hold ``columns``.

    Raises:
        RunDirectoryError: one line naming the file, if it cannot be parsed or lacks a column.
    """
    import pandas as pd

    from fleet_rl.errors import RunDirectoryError

    try:
        df = read_episodes(path) if episodes else pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as err:
        raise unreadable(path, err) from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise RunDirectoryError(f"{path} cannot be read (no column {', '.join(missing)})")
    return df


def write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")


def write_results(out_dir: Path, state: dict, sweep: bool) -> None:
    """(Re)write a run's result files from its checkpoint ``state``; they always match the checkpoint."""
    columns = EPISODE_COLUMNS + (SWEEP_COLUMNS if sweep else [])
    extra = {k: None for row in state["rows"] for k in row if k not in columns}  # e.g. a fleet's strategy
    write_csv(out_dir / EPISODES_CSV, state["rows"], columns + list(extra))
    if sweep:
        write_csv(out_dir / CORRELATIONS_CSV, state["correlation_rows"], CORRELATION_COLUMNS)
    write_json(out_dir / MATRICES_JSON, state["matrices"])
    write_json(
        out_dir / STATUS_JSON,
        {
            "finished": bool(state["finished"]),
            "rows": len(state["rows"]),
            "config_hash": state["config_hash"],
            "code_versions": state.get("code_versions", []),
            "machines": state.get("machines", []),
        },
    )
