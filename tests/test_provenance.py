"""Provenance: the code version keys reuse of saved runs; config.json's git commit and package versions."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import jax
import numpy as np

from ris_jax.run import provenance, store

ROOT = Path(__file__).resolve().parents[1]


def _tree(root, files):
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_code_version_is_the_sha256_of_the_sources_under_their_installed_paths_and_follows_every_edit(
    tmp_path, monkeypatch
):
    # A checkout: envs/ beside ris_jax/, imported as ris_jax.envs.
    files = {"ris_jax/a.py": "x = 1\n", "ris_jax/sub/b.py": "y = 2\n", "envs/c.py": "z = 3\n", "ris_jax/notes.txt": "-"}
    _tree(tmp_path / "checkout", files)
    folders = {"ris_jax": tmp_path / "checkout/ris_jax", "ris_jax.envs": tmp_path / "checkout/envs"}
    monkeypatch.setattr(provenance, "source_folders", lambda: folders)
    digest = hashlib.sha256()
    for name, text in (("ris_jax/a.py", "x = 1\n"), ("ris_jax/envs/c.py", "z = 3\n"), ("ris_jax/sub/b.py", "y = 2\n")):
        digest.update(name.encode() + b"\0" + text.encode() + b"\0")  # sorted installed paths; .txt is no source
    assert provenance.code_version.__wrapped__() == digest.hexdigest()[:16]
    # A wheel: the same sources with envs inside ris_jax have the same version.
    _tree(
        tmp_path / "wheel", {"ris_jax/a.py": "x = 1\n", "ris_jax/sub/b.py": "y = 2\n", "ris_jax/envs/c.py": "z = 3\n"}
    )
    folders = {"ris_jax": tmp_path / "wheel/ris_jax", "ris_jax.envs": tmp_path / "wheel/ris_jax/envs"}
    assert provenance.code_version.__wrapped__() == digest.hexdigest()[:16]
    (tmp_path / "wheel/ris_jax/envs/c.py").write_text("z = 4\n")
    assert provenance.code_version.__wrapped__() != digest.hexdigest()[:16]


def test_the_sources_are_this_checkouts_packages():
    assert provenance.source_folders() == {"ris_jax": ROOT / "ris_jax", "ris_jax.envs": ROOT / "envs"}


def test_saved_result_of_another_code_version_is_recomputed_not_reused(tmp_path, monkeypatch, caplog):
    path = tmp_path / "runs.npz"
    spec = {"config": {"beta": 0.5}, "seeds": 2}
    store.save_result(path, {"x": np.arange(3)}, store.fingerprint_text(spec))
    np.testing.assert_array_equal(store.load_npz(path, store.fingerprint_text(spec), "runs")["x"], np.arange(3))
    monkeypatch.setattr(store, "code_version", lambda: "0" * 16)  # the same config under changed code
    assert store.load_npz(path, store.fingerprint_text(spec), "runs") is None
    assert "belongs to another run" in caplog.text and not path.exists()


def test_provenance_names_the_commit_and_the_installed_versions():
    record = provenance.provenance()
    assert re.fullmatch(r"[0-9a-f]{40}", record["git"]["commit"]) and isinstance(record["git"]["dirty"], bool)
    assert record["packages"]["jax"] == jax.__version__ and record["packages"]["numpy"] == np.__version__
    assert record["code_version"] == provenance.code_version() and record["argv"]


def test_xla_cpu_isa_is_the_best_instruction_set_of_the_cpu_capped_by_the_flag():
    avx2_cpu = {"sse4_2", "avx", "avx2", "fma"}
    assert provenance.xla_cpu_isa(avx2_cpu, "") == "AVX2"
    assert provenance.xla_cpu_isa(avx2_cpu | {"avx512f", "avx512_vnni"}, "") == "AVX512_VNNI"
    assert provenance.xla_cpu_isa(avx2_cpu | {"avx512f"}, "--xla_cpu_max_isa=AVX") == "AVX"
    assert provenance.xla_cpu_isa(avx2_cpu, "--foo --xla_cpu_max_isa=avx512") == "AVX2"  # a cap above the CPU
    assert provenance.xla_cpu_isa({"avx512f", "avx2"}, "") is None  # no unbroken prefix: not an x86-64 flag set
    assert provenance.xla_cpu_isa(set(), "") is None


def test_config_json_records_the_machine(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=SSE4_2")
    record = provenance.provenance()["machine"]
    assert record["xla_flags"] == "--xla_cpu_max_isa=SSE4_2" and record["cpu"] and record["cpu_count"] >= 1
    if jax.default_backend() == "cpu":
        assert record["accelerator"] is None and record["xla_cpu_isa"] in (None, "SSE4_2")
