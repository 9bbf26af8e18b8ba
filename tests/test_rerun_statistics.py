"""A chaotic run reproduces statistically on any x86-64 CPU: a rerun of a stored sweep, seed by seed.

A sweep long enough to be chaotic (5,000 updates per run) is not reproducible across instruction sets:
under ``--xla_cpu_max_isa=SSE4_2`` about half of its runs end elsewhere than under this machine's AVX2.
What must hold everywhere is its distribution. The stored reference (tests/data/statistical/) holds pi's
final evaluation return of every run, 40 seeds at beta 0 and 40 at beta 1; the test reruns the command and
checks, per beta, that the rerun and the stored runs are one distribution (two-sided Mann-Whitney U,
p >= ``ALPHA``), and that the verdict is the same (beta 0 beats beta 1, one-sided U, p < 0.05).

False failures: if a rerun were a fresh sample of the same distribution (it is closer: same seeds), each U
test fails with probability ``ALPHA``, the two together at most 0.2%, and the verdict test fails with
probability below 0.1% (resampling the stored runs). What it catches: with 40 against 40 seeds it detects
a shift of 1.0 seed SD of either beta's final return with 80% power (1.2 SDs with 95%; simulated by
resampling the stored runs), and ``test_the_check_separates_the_two_betas`` checks on the stored data that a change as
large as beta's own effect fails it. A changed random stream alone does not fail it (that is what the
pinned short runs of test_pinned_results.py catch); a changed learning outcome does.

Regenerate after a deliberate change of results with ``python tests/test_rerun_statistics.py --regenerate``
and say why in the commit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

pytestmark = pytest.mark.isa

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "tests" / "data" / "statistical" / "sweep_final_eval.json"
ALPHA = 0.001
"""Level of each rerun-against-stored test: small, since on another CPU it is tested every time."""
VERDICT_ALPHA = 0.05
ARGS = (
    "--algos ris-off-pac --betas 0 1 --seeds 40 --gap 1 --form exact --total-steps 40000 --num-envs 8"
    " --num-logs 1 --segments 1 --eval-episodes 4 --quiet"
).split()


def _final_eval_returns(out: Path) -> dict[float, np.ndarray]:
    """pi's final evaluation return of every run of a sweep folder, per beta, in seed order."""
    with np.load(out / "runs_ris-off-pac.npz", allow_pickle=False) as runs:
        beta, seed, final = runs["beta"], runs["seed"], runs["eval_return"][:, -1]
    return {float(b): final[beta == b][np.argsort(seed[beta == b])] for b in np.unique(beta)}


def _rerun(out: Path) -> dict[float, np.ndarray]:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "sweep_beta.py"), "--out", str(out), *ARGS],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"sweep failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return _final_eval_returns(out)


def _stored() -> dict[float, np.ndarray]:
    reference = json.loads(REFERENCE.read_text())
    assert reference["args"] == ARGS, "the stored reference was made by another command: regenerate it"
    return {float(beta): np.asarray(values) for beta, values in reference["eval_return"].items()}


def _same_distribution(got: np.ndarray, stored: np.ndarray) -> float:
    return float(stats.mannwhitneyu(got, stored, alternative="two-sided").pvalue)


def _beta_zero_beats_beta_one(returns: dict[float, np.ndarray]) -> float:
    return float(stats.mannwhitneyu(returns[0.0], returns[1.0], alternative="greater").pvalue)


def test_a_rerun_matches_the_stored_runs_in_distribution_and_verdict(tmp_path):
    stored, got = _stored(), _rerun(tmp_path / "sweep")
    assert sorted(got) == sorted(stored) == [0.0, 1.0]
    for beta in stored:
        assert got[beta].shape == stored[beta].shape == (40,)
        p = _same_distribution(got[beta], stored[beta])
        assert p >= ALPHA, (
            f"beta {beta}: the rerun's final returns (mean {got[beta].mean():.1f}) are not the stored runs' "
            f"(mean {stored[beta].mean():.1f}): Mann-Whitney p = {p:.2g}"
        )
    assert _beta_zero_beats_beta_one(stored) < VERDICT_ALPHA
    p = _beta_zero_beats_beta_one(got)
    assert p < VERDICT_ALPHA, f"the rerun no longer finds beta 0 better than beta 1 (p = {p:.2g})"


def test_the_check_separates_the_two_betas():
    """A change as large as beta's effect (beta 1's runs in place of beta 0's) fails the distribution check."""
    stored = _stored()
    assert _same_distribution(stored[1.0], stored[0.0]) < ALPHA


if __name__ == "__main__" and sys.argv[1:2] == ["--regenerate"]:
    import tempfile

    sys.path.insert(0, str(ROOT))
    from ris_jax.run.provenance import provenance

    with tempfile.TemporaryDirectory() as tmp:
        returns = _rerun(Path(tmp) / "sweep")
    record = provenance()
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(
        json.dumps(
            {
                "command": "python experiments/sweep_beta.py " + " ".join(ARGS),
                "args": ARGS,
                "machine": record["machine"],
                "git": record["git"],
                "code_version": record["code_version"],
                "eval_return": {str(beta): values.tolist() for beta, values in returns.items()},
            },
            indent=1,
        )
        + "\n"
    )
    print(f"wrote {REFERENCE}")
