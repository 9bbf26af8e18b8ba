"""The verdict table: every verdict the builders return, with the derived ones (no stored data), in the paper's
printed order."""

from __future__ import annotations

from ris_jax.studies.analysis import markdown_table

DERIVED = [
    {
        "claim": "Proposition 1: mu_beta <= 1/beta",
        "verdict": "holds (derived)",
        "evidence": "eq. 4 is 1/(beta + (1 - beta) e^(b - pi)) and the exact weight 1/(beta + (1 - beta) b/pi); the "
        "second term is >= 0 in both (`tests/test_weights.py` checks the bound for any finite input)",
    },
    {
        "claim": "Lemma 2: at beta = 1 the RIS estimator is 1/(1 - gamma)",
        "verdict": "does not hold (derived)",
        "evidence": "at beta = 1 the weight is 1 (Lemma 3), so the estimator is the plain average of R under b, "
        "E_b[R]; it equals 1/(1 - gamma) only when every R is the discounted return of a reward of 1 per step",
    },
    {
        "claim": "Proposition 3: at beta = 1 the RIS off-policy gradient is the on-policy gradient",
        "verdict": "holds as a formula; as an estimate of the gradient only when b = pi (derived)",
        "evidence": "with weight 1 the update is the on-policy actor-critic step applied to actions of b: "
        "E_b[grad log pi delta], the uncorrected estimator, biased unless b = pi",
    },
    {
        "claim": "Theorem 3: at beta = 1 the variance is -2 gamma / ((1 - gamma^2)(1 - gamma))",
        "verdict": "does not hold (derived)",
        "evidence": "the expression is negative for every gamma in (0, 1) (-9950 at gamma = 0.99), and a variance "
        "cannot be; it also contradicts Theorem 4 (0 at beta = 1)",
    },
]


PRINTED_ORDER = (
    "Proposition 1",
    "Lemma 1",
    "Lemma 2",
    "Lemma 3",
    "Proposition 3",
    "Theorem 1",
    "Theorem 2",
    "Theorem 3",
    "Theorem 4",
)
"""The paper's statements in the order printed; the experiments' claims follow them."""


def _printed_rank(claim: str) -> int:
    return next((i for i, name in enumerate(PRINTED_ORDER) if claim.startswith(name)), len(PRINTED_ORDER))


def verdict_table(verdicts: list[dict[str, str]]) -> str:
    """The table of ``verdicts`` (rows with claim, verdict, evidence, budget, seeds, source) and ``DERIVED``."""
    derived = [{**v, "budget": "--", "seeds": "--", "source": "--"} for v in DERIVED]
    ordered = sorted([*verdicts, *derived], key=lambda v: _printed_rank(v["claim"]))
    rows = [[v["claim"], f"**{v['verdict']}**", v["budget"], v["seeds"], v["source"], v["evidence"]] for v in ordered]
    return markdown_table(["paper statement", "verdict", "budget", "seeds", "stored data", "evidence"], rows)
