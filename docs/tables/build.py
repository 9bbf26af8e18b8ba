"""Which builder makes which generated block of which page (RESULTS.md, USAGE.md, BENCHMARKS.md), and the block
rewriting; ``main`` is the command line (``python -m docs.tables [--check]``)."""

from __future__ import annotations

import argparse
import functools
import re
import sys
from collections.abc import Callable
from pathlib import Path

from docs.tables import benchmarks, claims, comparison, design, provenance, regime_map, stored, sweeps
from docs.tables.verdicts import verdict_table

BLOCK = re.compile(r"<!-- table:(?P<name>[\w-]+) -->\n(?P<body>.*?)<!-- /table:(?P=name) -->", re.S)
"""A generated block: its name and its body (the table) between the markers."""


SECTIONS: dict[str, Callable[[], tuple[str, list[dict[str, str]]]]] = {
    "regime_map": regime_map.regime_map,
    "variance_vs_beta": claims.variance_vs_beta,
    "q_estimators": claims.q_estimators,
    "gap_factor": claims.gap_factor,
    "stable_learning": claims.stable_learning,
    "cartpole_sweeps": sweeps.cartpole_sweeps,
    "design_table1": design.design_table1,
    "design_families": design.design_families,
    "paper_table1": comparison.paper_budget_table1,
    "paper_table2": comparison.paper_budget_table2,
    "kruskal_separation": comparison.kruskal_separation,
    "ppo_peer": comparison.ppo_peer,
    "provenance": provenance.provenance_table,
}
"""The builders of RESULTS.md's blocks, by block name: each returns its table and its verdict rows."""

PAGE_SECTIONS: dict[str, dict[str, Callable[[], str]]] = {
    "USAGE_MD": {"sweep_default": sweeps.sweep_default},
    "BENCHMARKS_MD": benchmarks.SECTIONS,
}
"""The generated blocks of the other pages (same markers as RESULTS.md's): per page, named by its path's attribute
of ``stored``, the builder of each block by name."""


def build_tables() -> dict[str, str]:
    """``{block name: markdown}`` for every generated block of RESULTS.md, the verdict table included."""
    tables, verdicts = {}, []
    for name, section in SECTIONS.items():
        tables[name], rows = section()
        verdicts += rows
    tables["verdicts"] = verdict_table(verdicts)
    return tables


def build_page_tables(page: str) -> dict[str, str]:
    """``{block name: markdown}`` for every generated block of ``page`` (a key of ``PAGE_SECTIONS``)."""
    return {name: section() for name, section in PAGE_SECTIONS[page].items()}


def pages() -> list[tuple[Path, Callable[[], dict[str, str]]]]:
    """Every page with generated blocks and the function that rebuilds its blocks (paths looked up now)."""
    others = [(getattr(stored, page), functools.partial(build_page_tables, page)) for page in PAGE_SECTIONS]
    return [(stored.RESULTS_MD, build_tables), *others]


def blocks(text: str) -> dict[str, str]:
    """The generated blocks of a markdown text, ``{name: body}``."""
    return {m["name"]: m["body"] for m in BLOCK.finditer(text)}


def rewrite(text: str, tables: dict[str, str]) -> str:
    """``text`` with the body of each block replaced by ``tables[name]``; a block without a table is an error."""
    missing = sorted(set(blocks(text)) - set(tables))
    if missing:
        raise KeyError(f"the file has blocks that no builder makes: {missing}")
    return BLOCK.sub(lambda m: f"<!-- table:{m['name']} -->\n{tables[m['name']]}<!-- /table:{m['name']} -->", text)


def main(argv=None) -> int:
    """Rewrite the blocks of every page that differ from their rebuilt tables; with ``--check`` rewrite nothing and
    return 1 if any differs."""
    parser = argparse.ArgumentParser(
        prog="python -m docs.tables",
        description="Rebuild the generated tables of docs/RESULTS.md, docs/USAGE.md and BENCHMARKS.md from docs/results/.",
    )
    parser.add_argument("--check", action="store_true", help="exit 1 if a generated block of a page differs")
    args = parser.parse_args(argv)
    differ = []
    for path, build in pages():
        text = path.read_text()
        new = rewrite(text, build())
        if new == text:
            continue
        differ.append(path.name)
        if not args.check:
            path.write_text(new)
    if args.check and differ:
        print(f"{', '.join(differ)} differ from the tables rebuilt from docs/results/", file=sys.stderr)
        return 1
    return 0
