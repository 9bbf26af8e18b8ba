"""Checksums: bytes zeroed in every kind of saved file are detected on load; the stored results still load.

Each kind is damaged as a disk or a careless copy would, 300 zero bytes (fewer
where the file is smaller), and then loaded the way the library loads it: an
npz result (its members' zip CRC-32), a JSON file (its SHA-256), an orbax
checkpoint (the SHA-256 of its folder, in its progress file) and a grid's saved
policies (both). What can be recomputed is reported in one line and recomputed;
a policy file handed to ``evaluate.py`` is refused.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from ris_jax.commands import evaluate
from ris_jax.learners.config import ConfigError, TrainConfig
from ris_jax.run import grid as grid_lib
from ris_jax.run import policy_io, store

ROOT = Path(__file__).resolve().parents[1]


def _zero(path: Path, where: float, count: int = 300) -> None:
    """Zero ``count`` bytes of ``path`` starting at the fraction ``where`` of its length (at most the whole file)."""
    data = bytearray(path.read_bytes())
    count = min(count, len(data) // 2)
    start = min(int(len(data) * where), len(data) - count)
    data[start : start + count] = bytes(count)
    path.write_bytes(bytes(data))


def _largest_file(folder: Path) -> Path:
    return max((p for p in folder.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


@pytest.mark.parametrize("where", [0.0, 0.3, 0.6, 0.95])
def test_zeroed_bytes_in_an_npz_are_reported_and_the_file_recomputed(tmp_path, caplog, where):
    path = tmp_path / "runs_x.npz"
    store.save_result(path, {"eval_return": np.arange(2000, dtype=np.float32).reshape(20, 100)}, "fp")
    _zero(path, where)
    with caplog.at_level(logging.WARNING, "ris_jax.run.store"):
        assert store.load_npz(path, "fp", "x") is None
    assert "ignoring runs_x.npz: it is unreadable" in caplog.text and "recomputing x" in caplog.text
    assert not path.exists()


def test_a_json_file_carries_its_checksum_and_a_changed_or_zeroed_one_is_refused(tmp_path):
    path = tmp_path / "sweep_spec.json"
    spec = {"betas": [0.0, 0.5], "config": {"env": "CartPole-v1", "total_steps": 1024}}
    store.save_json(path, spec)
    assert store.CHECKSUM_KEY in json.loads(path.read_text()) and store.load_json(path) == spec
    path.write_text(path.read_text().replace("1024", "1025"))
    with pytest.raises(store.Damaged, match="sweep_spec.json does not match its checksum"):
        store.load_json(path)
    store.save_json(path, spec)
    _zero(path, 0.5, 20)
    with pytest.raises(json.JSONDecodeError):
        store.load_json(path)
    with pytest.raises(store.FolderConflict, match="sweep_spec.json is unreadable"):
        store.claim_folder(tmp_path, "sweep_spec.json", spec, ("runs_*.npz",), fresh=False)


@struct.dataclass
class _State:
    update: jnp.ndarray
    weights: jnp.ndarray


def test_zeroed_bytes_in_a_checkpoint_start_the_run_over(tmp_path, caplog):
    checkpoints = store.Checkpoints(tmp_path, "x", "fp")
    state = _State(update=jnp.full((2,), 6, jnp.int32), weights=jnp.arange(2 * 500, dtype=jnp.float32).reshape(2, 500))
    metrics = {"eval_return": np.ones((2, 2), np.float32)}
    checkpoints.save(2, state, metrics, padded_runs=2)
    options = {"padded_runs": 2, "num_chunks": 4, "updates_per_chunk": 3}
    done, restored, _ = checkpoints.load(state, **options)
    assert done == 2 and np.array_equal(restored.weights, state.weights)
    _zero(_largest_file(tmp_path / "checkpoint_x" / "chunk_2"), 0.5)
    with caplog.at_level(logging.WARNING, "ris_jax.run.store"):
        assert checkpoints.load(state, **options) is None
    assert "ignoring progress_x.npz: its checkpoint chunk_2 does not match its checksum" in caplog.text
    assert not (tmp_path / "checkpoint_x").exists()


@pytest.fixture
def saved_grid(tmp_path):
    """A grid's finished results and saved policies (zeros: nothing is trained), as a sweep leaves them."""
    config = TrainConfig(algo="ris-off-pac", env="CartPole-v1", total_steps=256, num_envs=4, num_logs=2)
    grid = grid_lib.Grid(config, {"beta": (0.0, 1.0)}, seeds=1)
    name = "ris-off-pac"
    fingerprint = store.fingerprint_text({**grid.fingerprint(), "name": name})
    abstract = policy_io.abstract_policies(config, grid.num_runs)
    policies = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), abstract)
    policy_io.save_policies(tmp_path, name, grid, fingerprint, policies)
    result = {key: np.zeros((grid.num_runs, 2), np.float32) for key in grid_lib._REQUIRED}
    result.update(grid_lib.run_columns(grid))
    grid_lib.save_finished(grid, tmp_path, name, result)
    assert grid_lib.finished_result(grid, tmp_path, name) is not None
    return tmp_path, grid, name


@pytest.mark.parametrize("damaged", ["final", "policy.json"])
def test_zeroed_policies_are_refused_by_evaluate_and_recomputed_by_a_sweep(saved_grid, capsys, caplog, damaged):
    folder, grid, name = saved_grid
    policy_io.load_policies(folder, name)  # whole: loads
    out = policy_io.policy_folder(folder, name)
    target = _largest_file(out / "final") if damaged == "final" else out / "policy.json"
    _zero(target, 0.4, 300 if damaged == "final" else 20)
    with pytest.raises(ConfigError, match="damaged|unreadable"):
        policy_io.load_policies(folder, name)
    with pytest.raises(SystemExit) as raised:
        evaluate.main([str(folder), "--algo", name, "--beta", "0", "--episodes", "1"])
    err = capsys.readouterr().err
    assert raised.value.code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    with caplog.at_level(logging.WARNING, "ris_jax.run.store"):
        assert grid_lib.finished_result(grid, folder, name) is None
    assert f"ignoring runs_{name}.npz: its policies are damaged" in caplog.text and f"recomputing {name}" in caplog.text
    assert not (folder / f"runs_{name}.npz").exists() and not out.exists()


def test_the_stored_results_still_load():
    """docs/results/ was written before checksums: its JSON files load without one, its npz members pass their
    CRC-32."""
    results = ROOT / "docs" / "results"
    jsons, npzs = sorted(results.rglob("*.json")), sorted(results.rglob("*.npz"))
    assert jsons and npzs
    for path in jsons:
        store.load_json(path)
    for path in npzs:
        store.read_npz(path)
