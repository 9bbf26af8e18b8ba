"""Per-seed scores of sweep_beta.py outputs, and the paired before/after comparison."""

import csv
import sys

import numpy as np
from scipy import stats

sys.path.insert(0, ".")
from ris_jax.studies.report import run_scores


def per_seed(npz_path, label, out_path):
    d = dict(np.load(npz_path))
    scores = run_scores(d)
    auc = np.mean(d["eval_return"], axis=1)
    rows = []
    for i in range(len(d["seed"])):
        rows.append(
            {
                "variant": label,
                "beta": float(d["beta"][i]),
                "seed": int(d["seed"][i]),
                "eval_return_final": float(scores["eval_return"][i]),
                "eval_return_mean_over_chunks": float(auc[i]),
                "return_last100": float(scores["return_last100"][i]),
                "first_nonfinite": int(d["first_nonfinite"][i]),
                "finite": bool(scores["finite"][i]),
            }
        )
    with open(out_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return rows


out = "docs/results/ng_batched"
runs = {
    "before": per_seed(
        "/tmp/ng_sweep_before10/runs_ris-off-pnac.npz",
        "pnac-full-before (main, per-score damping)",
        f"{out}/per_seed_pnac_before.csv",
    ),
    "after": per_seed(
        "/tmp/ng_sweep_after10/runs_ris-off-pnac.npz",
        "pnac-full-after (batched, per-update damping)",
        f"{out}/per_seed_pnac_after.csv",
    ),
    "pac": per_seed(
        "/tmp/ng_sweep_pac10/runs_ris-off-pac.npz", "pac (no Fisher; reference)", f"{out}/per_seed_pac.csv"
    ),
}
for key in ("eval_return_final", "eval_return_mean_over_chunks", "return_last100"):
    b = np.array([r[key] for r in runs["before"]])
    a = np.array([r[key] for r in runs["after"]])
    p = np.array([r[key] for r in runs["pac"]])
    diff = a - b
    t = stats.ttest_rel(a, b)
    w = stats.wilcoxon(a, b)
    ci = stats.t.ppf(0.975, len(diff) - 1) * diff.std(ddof=1) / np.sqrt(len(diff))
    print(
        f"{key}: before {b.mean():.1f}  after {a.mean():.1f}  pac {p.mean():.1f}  after-before {diff.mean():+.1f} +- {ci:.1f} (95% CI, paired over {len(diff)} runs)  paired t p={t.pvalue:.2f}  wilcoxon p={w.pvalue:.2f}"
    )
    for beta in (0.0, 0.5, 1.0):
        m = np.array([r["beta"] == beta for r in runs["before"]])
        print(f"   beta {beta}: before {b[m].mean():.1f} after {a[m].mean():.1f} pac {p[m].mean():.1f}")
print("nonfinite:", {k: sum(not r["finite"] for r in v) for k, v in runs.items()})
