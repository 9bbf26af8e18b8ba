"""RESULTS.md's regime map: the table of every regime and a verdict per environment and weight form, rebuilt from
the per-run arrays of ``docs/results/regime_map/`` by ``ris_jax.studies.paper.regime_map`` (the code that wrote
``summary.md``)."""

from __future__ import annotations

from typing import Any

from docs.tables import stored
from ris_jax.run import store
from ris_jax.studies.paper import regime_map as study


def _stored_config(record: dict[str, Any]) -> study.RegimeMapConfig:
    """The study of a ``config.json`` (its lists back to tuples)."""
    fields = {k: tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v
              for k, v in record.items()}  # fmt: skip
    return study.RegimeMapConfig(**fields)


def regime_map() -> tuple[str, list[dict[str, str]]]:
    """The regime table (``regime_map.regime_table``) and one verdict per environment and RIS form."""
    folder = stored.DATA / "regime_map"
    config = _stored_config(stored.config(folder)["study"])
    results = {name: store.read_npz(folder / f"runs_{name}.npz") for name in config.grids()}
    rows = study.regime_rows(config, results)["regimes"]
    lines = iter(study.findings(rows))
    verdicts = []
    for env in config.envs:
        for weighting in config.ris_weightings:
            form = study.WEIGHTINGS[weighting]["form"]
            these = [r for r in rows if r["env"] == env and r["form"] == form]
            matters = [r["regime"] for r in these if r["beta_matters"]]
            verdicts.append(
                {
                    "claim": f'"the choice of beta matters" (regime map: {env}, RIS-off-PAC, '
                    f"{'exact' if form == 'exact' else 'eq. 4'} weight)",
                    "verdict": f"beta matters in {len(matters)} of {len(these)} behaviours ({', '.join(matters)})"
                    if matters
                    else f"no detectable effect of beta in any of the {len(these)} behaviours",
                    "evidence": next(lines).removeprefix("- "),
                    "budget": f"{config.task(env).env_steps:,} env steps per run; behaviours "
                    + ", ".join(study.regime_label(g) for g in config.gaps),
                    "seeds": f"{config.seeds} seeds per beta (key s of split(PRNGKey({config.key_seed}), "
                    f"{config.seeds})); Holm over {config.num_tests} Kruskal-Wallis tests",
                    "source": f"`{stored.rel(folder / f'runs_{study.program_name(env, weighting)}.npz')}`",
                }
            )
    return study.regime_table(rows), verdicts
