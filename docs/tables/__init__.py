"""Every table of docs/RESULTS.md, docs/USAGE.md and BENCHMARKS.md, rebuilt from docs/results/.

Each table sits in RESULTS.md between ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->``;
``build.build_tables()`` recomputes all of them from the stored per-run / per-seed / per-MDP files
(no training), and the verdict table from the same numbers, so no number in a table can
drift from its data. The comparison's tables read every folder under ``docs/results/compare_*/``
that holds a ``config.json`` and ``runs_*.npz`` (``compare_paper/limit``, later ``nolimit``,
Humanoid's), so a comparison stored in that layout joins them on the next run.
USAGE.md's and BENCHMARKS.md's generated blocks (``build.PAGE_SECTIONS``: the default sweep's table, every
benchmark table with its command and machine) use the same markers. ``tests/test_results_tables.py`` and
``tests/test_benchmarks_tables.py`` fail when a block of a page differs.

    python -m docs.tables           # rewrite the blocks of every page (or: make tables)
    python -m docs.tables --check   # exit 1 if any block differs

These builders are tied to this repository's docs layout, so they live here and not in the
``ris_jax`` library; what is general (reading a stored comparison back, ``ris_jax.studies.compare.load_comparison``;
trend tests, ``ris_jax.core.stats.trend``) is the library's. One module per responsibility:

- ``stored``: where the stored results are and how their files are read.
- ``cells``: how the tables write numbers, and the significance level of their verdicts.
- ``claims``: the paper-claim tables (variance versus beta, Q-estimators, gap factor, stable learning).
- ``sweeps``: the CartPole-v1 sweep tables (RESULTS.md's and USAGE.md's).
- ``benchmarks``: BENCHMARKS.md's tables, each with the command and the machine of its stored file.
- ``comparison``: the comparison's tables and verdicts (the old aggregates, the paper budgets, our PPO
  against rejax's, the Kruskal-Wallis separation).
- ``verdicts``: the derived verdicts and the verdict table, in the paper's printed order.
- ``build``: which builder makes which block, and the block rewriting (``main``: the command line).

The paper's statements are numbered as printed (the paper's Lemmas 1-3, Propositions 1-3,
Theorems 1-4; its Lemmas share the Theorem counter, which is reset before Theorem 1).
"""
