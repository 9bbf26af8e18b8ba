"""Which code made each stored result: every ``config.json`` under ``docs/results/``, its commit and code version,
and whether that version is the code of this checkout (``ris_jax.run.provenance.code_version``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from docs.tables import stored
from ris_jax.run.provenance import code_version
from ris_jax.studies.analysis import markdown_table


def result_folders() -> list[Path]:
    """Every folder under ``docs/results/`` that holds a ``config.json``, in path order."""
    return sorted(path.parent for path in stored.DATA.rglob("config.json"))


def commit_of(cfg: dict[str, Any]) -> str | None:
    """The git commit a stored config records (``git.commit``; ``git_commit`` in older files), or None."""
    git = cfg.get("git") or {}
    return git.get("commit") or cfg.get("git_commit")


def provenance_table() -> tuple[str, list[dict[str, str]]]:
    """One row per stored result folder: when it was made, by which commit and code version, and whether its code version is the current one. No verdict rows."""
    current = code_version()
    rows = []
    for folder in result_folders():
        cfg = stored.config(folder)
        commit, version = commit_of(cfg), cfg.get("code_version")
        dirty = " (with uncommitted changes)" if (cfg.get("git") or {}).get("dirty") else ""
        rows.append(
            [
                f"`{stored.rel(folder)}/`",
                (cfg.get("utc_time") or "not recorded")[:16].replace("T", " "),
                f"{commit[:7]}{dirty}" if commit else "not recorded",
                version or "not recorded",
                "**yes**" if version == current else "no",
            ]
        )
    headers = ["folder", "made (UTC)", "commit", "code version", f"current code ({current})?"]
    return markdown_table(headers, rows), []
