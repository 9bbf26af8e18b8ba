"""Growing a saved sweep by seeds: only the new seeds are computed, the saved ones are reused after their
fingerprint checks, and the merged results (and saved policies) equal a fresh sweep's bit for bit."""

from __future__ import annotations

import dataclasses
import json
import shutil

import jax
import numpy as np
import pytest

from ris_jax.learners.config import TrainConfig
from ris_jax.run import grid as grid_lib
from ris_jax.run import policy_io, store
from ris_jax.studies import sweep

ALGO = "ris-off-pac"
CONFIG = TrainConfig(env="CartPole-v1", total_steps=1024, num_envs=4, num_logs=2, eval_episodes=2)
SMALL = sweep.SweepSpec(CONFIG, (ALGO,), (0.0, 1.0), 2, segments=2)
GROWN = dataclasses.replace(SMALL, seeds=3)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """``{label: (folder, results, num_runs of every grid computed)}`` of a fresh 3-seed sweep, a 2-seed sweep
    grown to 3, and the same 2-seed folder grown after its results file was damaged."""
    base = tmp_path_factory.mktemp("grow")
    computed: list[int] = []
    original = grid_lib.GridRun.__init__

    def spy(self, grid, *args, **kwargs):
        computed.append(grid.num_runs)
        original(self, grid, *args, **kwargs)

    patch = pytest.MonkeyPatch()
    patch.setattr(grid_lib.GridRun, "__init__", spy)
    try:
        out = {}
        out["fresh"] = (base / "fresh", sweep.run_sweep(GROWN, base / "fresh"), computed[:])
        sweep.run_sweep(SMALL, base / "grown")
        shutil.copytree(base / "grown", base / "damaged")
        (base / "damaged" / f"runs_{ALGO}.npz").write_bytes(b"not an npz")
        for label in ("grown", "damaged"):
            computed.clear()
            out[label] = (base / label, sweep.run_sweep(GROWN, base / label), computed[:])
    finally:
        patch.undo()
    return out


def test_only_the_new_seeds_are_computed(runs):
    assert runs["fresh"][2] == [6]
    assert runs["grown"][2] == [2]  # 2 betas x the one new seed
    assert runs["damaged"][2] == [6]  # the damaged file is no reuse: the whole grid again


@pytest.mark.parametrize("label", ["grown", "damaged"])
def test_merged_results_equal_a_fresh_sweep_bit_for_bit(runs, label):
    fresh, grown = runs["fresh"][1][ALGO], runs[label][1][ALGO]
    assert sorted(grown) == sorted(fresh)
    for key, value in fresh.items():
        assert grown[key].dtype == value.dtype, key
        np.testing.assert_array_equal(grown[key], value, err_msg=key)
    folder = runs[label][0]
    saved = store.read_npz(folder / f"runs_{ALGO}.npz")
    for key, value in fresh.items():
        np.testing.assert_array_equal(saved[key], value, err_msg=key)
    assert json.loads((folder / "sweep_spec.json").read_text())["seeds"] == 3
    assert sorted(p.name for p in folder.glob("runs_*.npz")) == [f"runs_{ALGO}.npz"]  # the part file merged away


def test_merged_policies_equal_a_fresh_sweep(runs):
    fresh = policy_io.load_policies(runs["fresh"][0], ALGO)
    grown = policy_io.load_policies(runs["grown"][0], ALGO)
    assert grown.record["fingerprint"] == fresh.record["fingerprint"]
    np.testing.assert_array_equal(grown.runs["seed"], [0, 1, 2, 0, 1, 2])
    for got, want in zip(jax.tree.leaves(grown.params), jax.tree.leaves(fresh.params), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert not (runs["grown"][0] / "policies" / f"{ALGO}.seeds2-2").exists()


def test_a_grown_sweep_is_reused_and_fewer_seeds_are_refused(runs):
    folder = runs["grown"][0]
    again = sweep.run_sweep(GROWN, folder)[ALGO]
    np.testing.assert_array_equal(again["eval_return"], runs["fresh"][1][ALGO]["eval_return"])
    with pytest.raises(store.FolderConflict, match=r"seeds: saved 3, now 2"):
        sweep.run_sweep(SMALL, folder)
