"""The stage files' storage (harness/sweep/storage.py) on real folders: a worker's inputs copied
into its node's cache, its outputs back, an earlier attempt's files brought in first, deletions
carried over, paths translated both ways, the bytes counted, and a URI no filesystem opens refused
in one line. The sweeps that run through a storage on two Ray nodes are tests/test_two_nodes.py's."""
from __future__ import annotations

import os

import pytest

from harness.cli.errors import InputError
from harness.sweep.storage import CACHE_ENV, StageFiles, Storage, cache_root, staged


def write(path, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as f:
        f.write(data)


def test_a_stage_reads_from_and_writes_to_the_storage_through_its_node_cache(tmp_path, monkeypatch):
    run_dir, store_dir, node = tmp_path / "run", tmp_path / "storage", tmp_path / "node"
    monkeypatch.setenv(CACHE_ENV, str(node))
    write(str(store_dir / "datasets" / "d.h5"), b"x" * 1000)
    write(str(store_dir / "checkpoints" / "t1" / "policy_resume.pt"), b"r" * 10)     # an earlier attempt's
    storage = Storage(str(store_dir), str(run_dir))
    assert not storage.shared and storage.exists("datasets/d.h5") and not storage.exists("datasets/e.h5")
    spec = storage.worker_spec(StageFiles(get=("datasets/d.h5",), put=("checkpoints/t1",), resume=True, sync_s=60))
    kwargs = {"datasets": [str(run_dir / "datasets" / "d.h5")], "out_dir": str(run_dir / "checkpoints" / "t1"),
              "other": "/elsewhere/x"}

    def stage(datasets, out_dir, other):
        assert datasets[0].startswith(cache_root(spec["uri"])) and open(datasets[0], "rb").read() == b"x" * 1000
        assert not os.path.exists(run_dir)                         # the worker never touches the run folder
        assert os.path.isfile(os.path.join(out_dir, "policy_resume.pt"))    # resumed from the storage's copy
        write(os.path.join(out_dir, "policy_2.safetensors"), b"c" * 500)
        os.remove(os.path.join(out_dir, "policy_resume.pt"))     # a finished training deletes it
        return {"path": os.path.join(out_dir, "policy_2.safetensors"), "other": other}

    with staged(spec, kwargs) as (kw, back):
        out = stage(**kw)
    out = back(out)
    assert out["path"] == str(run_dir / "checkpoints" / "t1" / "policy_2.safetensors") and out["other"] == "/elsewhere/x"
    assert open(store_dir / "checkpoints" / "t1" / "policy_2.safetensors", "rb").read() == b"c" * 500
    assert not (store_dir / "checkpoints" / "t1" / "policy_resume.pt").exists()
    assert out["storage"]["read_mb"] == pytest.approx(1010 / 1e6) and out["storage"]["written_mb"] == pytest.approx(500 / 1e6)
    assert out["storage"]["files_read"] == 2 and out["storage"]["files_written"] == 1
    assert not any(n.startswith(".") for n in os.listdir(store_dir / "checkpoints" / "t1"))   # no temporaries left

    # the same input again on this node: its cached copy, nothing read
    with staged(storage.worker_spec(StageFiles(get=("datasets/d.h5",))), {"p": str(run_dir / "datasets" / "d.h5")}) as (kw, back):
        out = back({"p": kw["p"]})
    assert out["storage"]["read_mb"] == 0 and out["p"] == str(run_dir / "datasets" / "d.h5")


def test_a_failed_stage_copies_nothing_back(tmp_path, monkeypatch):
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "node"))
    storage = Storage(str(tmp_path / "storage"), str(tmp_path / "run"))
    spec = storage.worker_spec(StageFiles(put=("datasets/t-v1",)))
    with pytest.raises(RuntimeError):
        with staged(spec, {"out_dir": str(tmp_path / "run" / "datasets" / "t-v1")}) as (kw, _):
            write(os.path.join(kw["out_dir"], "half.h5"), b"h")
            raise RuntimeError("the stage failed")
    assert not storage.exists("datasets/t-v1/half.h5")


def test_the_run_folder_is_the_default_storage_and_copies_nothing(tmp_path):
    for uri in (None, str(tmp_path / "run")):
        storage = Storage(uri, str(tmp_path / "run"))
        assert storage.shared and storage.worker_spec(StageFiles(get=("a",))) is None
    kwargs = {"out_dir": str(tmp_path / "run" / "x")}
    with staged(None, kwargs) as (kw, back):
        assert kw is kwargs and back({"a": 1}) == {"a": 1}


def test_a_storage_no_filesystem_opens_is_one_line(tmp_path):
    with pytest.raises(InputError, match=r"^--storage: 'nosuchscheme://bucket/x' opens no filesystem") as e:
        Storage("nosuchscheme://bucket/x", str(tmp_path))
    assert "\n" not in str(e.value)


def test_a_run_folder_remembers_its_storage_for_a_rerun(tmp_path):
    run_dir = str(tmp_path / "run")
    os.makedirs(run_dir)
    assert Storage.recorded(run_dir) is None
    Storage(str(tmp_path / "storage"), run_dir).record()
    assert Storage.recorded(run_dir) == str(tmp_path / "storage")
    Storage(run_dir, run_dir).record()              # back to the run folder's own paths
    assert Storage.recorded(run_dir) is None


def test_a_storage_uri_names_its_filesystem(tmp_path, monkeypatch):
    """A ``file://`` URI opens pyarrow's local filesystem, as ``s3://`` or ``gs://`` open theirs."""
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "node"))
    write(str(tmp_path / "storage" / "datasets" / "d.h5"), b"d" * 10)
    storage = Storage(f"file://{tmp_path / 'storage'}", str(tmp_path / "run"))
    assert not storage.shared and storage.exists("datasets/d.h5")
    with staged(storage.worker_spec(StageFiles(get=("datasets/d.h5",))), {"p": str(tmp_path / "run" / "datasets" / "d.h5")}) as (kw, back):
        assert open(kw["p"], "rb").read() == b"d" * 10
        out = back({})
    assert out["storage"]["read_mb"] == pytest.approx(10 / 1e6)
