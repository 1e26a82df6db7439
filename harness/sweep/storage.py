"""Where a sweep's stage files live between stages: ``--storage URI``, as Ray Train's storage_path.

A stage's files are its demos (HDF5), its checkpoints and training log (and a stopped training's
resume file), a test's videos. By default they live in the run folder itself, which every worker
opens by path: right on one machine, or where every node mounts the run folder. With
``--storage URI`` (a local or NFS folder, ``s3://``, ``gs://``, anything pyarrow opens, or fsspec
where it is installed) they live there instead, under the same relative paths, and nothing but
the storage is shared:

- the driver hands each worker stage the relative paths it reads (``StageFiles.get``) and the
  folders it writes (``StageFiles.put``); the worker (``staged``) copies its inputs from the storage
  into a node-local cache (``HARNESS_STAGE_CACHE``, default ``<tmp>/harness-stage-cache``), runs the
  stage there, and copies back what the stage wrote before it returns, so the driver writes the
  record only once the files are in the storage;
- a training (``StageFiles.resume``) first copies its own folder from the storage (the checkpoints
  and resume file of an earlier attempt, perhaps on another node) and copies what changed back
  every ``sync_s`` seconds while it runs, so a training killed on one node resumes on another;
  files the stage deleted (a finished training's resume file) are deleted from the storage too;
- the paths a worker returns are the run folder's again (the driver never opens a worker's path),
  and each output names the node and the bytes the stage moved (``storage``: read and written).

Records, the plan, the results tables and the reports stay in the run folder; a test's chosen
videos are copied there by the driver (``Storage.fetch``), so the report links them as before.
A cached input is reused when its size matches the storage's; checkpoints are then checked
against their training's digests by the stage itself (harness/sweep/stages.py), demos by their
record's content-addressed id.
"""
from __future__ import annotations

import hashlib
import os
import tempfile
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from tasks.atomic import TMP_PREFIX

CACHE_ENV = "HARNESS_STAGE_CACHE"


@dataclass(frozen=True)
class StageFiles:
    """What a worker stage reads and writes, relative to the run folder: ``get``, files or folders
    it reads; ``put``, folders it writes into; ``resume``: its put folders are copied from the
    storage first (an earlier attempt's files) and back every ``sync_s`` seconds while it runs."""
    get: tuple[str, ...] = ()
    put: tuple[str, ...] = ()
    resume: bool = False
    sync_s: float = 60.0

    def to_dict(self) -> dict:
        return {"get": list(self.get), "put": list(self.put), "resume": self.resume, "sync_s": self.sync_s}


def open_filesystem(uri: str):
    """(a pyarrow FileSystem, the base path in it) for ``uri``; an InputError naming the URI when no
    filesystem opens it."""
    from pyarrow import fs as pafs
    try:
        return pafs.FileSystem.from_uri(uri if "://" in uri else os.path.abspath(uri))
    except Exception as e:  # noqa: BLE001 - pyarrow: ArrowInvalid for a scheme it lacks, OSError otherwise
        first = e
    try:
        import fsspec
        fs, path = fsspec.core.url_to_fs(uri)
        return pafs.PyFileSystem(pafs.FSSpecHandler(fs)), path
    except Exception:  # noqa: BLE001 - fsspec absent, or no implementation for the scheme
        from harness.cli.errors import InputError
        raise InputError(f"--storage: {uri!r} opens no filesystem ({_one_line(first)})") from None


class Storage:
    """The stage files' home. ``uri`` None (or the run folder itself): the run folder, shared by
    path, and nothing is copied. Otherwise a filesystem the driver and every worker open by URI."""

    def __init__(self, uri: str | None, run_dir: str):
        self.run_dir = os.path.abspath(run_dir)
        local = uri is not None and "://" not in uri
        self.uri = None if uri is None or (local and os.path.abspath(uri) == self.run_dir) else \
            (os.path.abspath(uri) if local else uri)
        self._fs = None
        if self.uri is not None:
            self._fs, self.base = open_filesystem(self.uri)

    @staticmethod
    def recorded(run_dir: str) -> str | None:
        """The storage an earlier sweep in ``run_dir`` kept its stage files in (RUN/storage.json)."""
        import json
        try:
            with open(os.path.join(run_dir, "storage.json")) as f:
                return json.load(f)["uri"]
        except (OSError, ValueError, KeyError):
            return None

    def record(self) -> None:
        """Notes in the run folder where its stage files are, so a rerun without ``--storage`` finds them."""
        import json

        from tasks.atomic import atomic_write
        path = os.path.join(self.run_dir, "storage.json")
        if self.shared:
            if os.path.exists(path):
                os.remove(path)
            return
        atomic_write(path, json.dumps({"uri": self.uri}) + "\n")

    @property
    def shared(self) -> bool:
        """Whether the stage files are the run folder's (every worker opens them by path)."""
        return self.uri is None

    def _p(self, rel: str) -> str:
        return self.base.rstrip("/") + "/" + rel.lstrip("/")

    def exists(self, rel: str) -> bool:
        """Whether the stage file ``rel`` (relative to the run folder) is in the storage."""
        if self.shared:
            return os.path.exists(os.path.join(self.run_dir, rel))
        from pyarrow import fs as pafs
        return self._fs.get_file_info(self._p(rel)).type != pafs.FileType.NotFound

    def fetch(self, rel: str) -> None:
        """Copies the stage file ``rel`` from the storage into the run folder (a test's video)."""
        if not self.shared:
            _download(self._fs, self._p(rel), os.path.join(self.run_dir, rel))

    def fetch_video(self, entry: dict) -> None:
        """Copies a test video's files (harness/evaluation/video.py's entry) into the run folder."""
        for rel in _video_paths(entry):
            self.fetch(rel)
        if entry.get("video"):
            folder = self._p(entry["video"][:-4] + "_voxels")
            for name in _remote_files(self._fs, folder):
                _download(self._fs, f"{folder}/{name}", os.path.join(self.run_dir, entry["video"][:-4] + "_voxels", name))

    def remove_video(self, entry: dict) -> None:
        """Deletes a dropped test video's files from the storage."""
        for rel in _video_paths(entry):
            try:
                self._fs.delete_file(self._p(rel))
            except (FileNotFoundError, OSError):
                pass
        if entry.get("video"):
            try:
                self._fs.delete_dir(self._p(entry["video"][:-4] + "_voxels"))
            except (FileNotFoundError, OSError):
                pass

    def worker_spec(self, files: StageFiles) -> dict | None:
        """What a worker needs to stage ``files`` (None: the run folder is shared, nothing to do)."""
        return None if self.shared else {"uri": self.uri, "run_dir": self.run_dir, **files.to_dict()}


def _video_paths(entry: dict) -> list[str]:
    return [entry[k] for k in ("video", "first", "last", "sidecar") if entry.get(k)]


# ------------------------------------------------------------------ the worker's side
def cache_root(uri: str) -> str:
    """This node's cache of the storage ``uri``: ``$HARNESS_STAGE_CACHE/<digest of the URI>``."""
    base = os.environ.get(CACHE_ENV) or os.path.join(tempfile.gettempdir(), "harness-stage-cache")
    return os.path.join(base, hashlib.sha256(uri.encode()).hexdigest()[:12])


class Traffic:
    def __init__(self):
        self.read = self.written = 0
        self.files_read = self.files_written = 0
        self.lock = threading.Lock()

    def add(self, read: int = 0, written: int = 0) -> None:
        with self.lock:
            self.read += read
            self.written += written
            self.files_read += bool(read)
            self.files_written += bool(written)

    def to_dict(self) -> dict:
        return {"read_mb": self.read / 1e6, "written_mb": self.written / 1e6,
                "files_read": self.files_read, "files_written": self.files_written}


def _download(fs, src: str, dst: str) -> int:
    """Copies the storage file ``src`` to the local ``dst`` (temp + rename); its size."""
    os.makedirs(os.path.dirname(dst) or ".", exist_ok=True)
    tmp = os.path.join(os.path.dirname(dst) or ".", f"{TMP_PREFIX}{uuid.uuid4().hex[:8]}-{os.path.basename(dst)}")
    n = 0
    with fs.open_input_stream(src) as fin, open(tmp, "wb") as fout:
        while chunk := fin.read(1 << 22):
            fout.write(chunk)
            n += len(chunk)
    os.replace(tmp, dst)
    return n


def _upload(fs, src: str, dst: str) -> int:
    """Copies the local ``src`` to the storage's ``dst``: written under a temporary name, then
    moved, so no reader sees half a file."""
    parent = dst.rsplit("/", 1)[0]
    fs.create_dir(parent, recursive=True)
    tmp = f"{parent}/{TMP_PREFIX}{uuid.uuid4().hex[:8]}-{dst.rsplit('/', 1)[1]}"
    n = 0
    with open(src, "rb") as fin, fs.open_output_stream(tmp) as fout:
        while chunk := fin.read(1 << 22):
            fout.write(chunk)
            n += len(chunk)
    fs.move(tmp, dst)
    return n


def _remote_files(fs, path: str) -> dict[str, int]:
    """The files under the storage's ``path`` (a file or a folder): relative name -> size."""
    from pyarrow import fs as pafs
    info = fs.get_file_info(path)
    if info.type == pafs.FileType.NotFound:
        return {}
    if info.type == pafs.FileType.File:
        return {"": info.size}
    out = {}
    for i in fs.get_file_info(pafs.FileSelector(path, recursive=True)):
        name = i.path[len(path.rstrip("/")) + 1:]
        if i.type == pafs.FileType.File and not os.path.basename(name).startswith(TMP_PREFIX):
            out[name] = i.size
    return out


def _local_files(root: str) -> dict[str, tuple[int, int]]:
    """The finished files under the local folder ``root``: relative name -> (size, mtime_ns)."""
    out = {}
    for d, _, names in os.walk(root):
        for n in names:
            if n.startswith(TMP_PREFIX):
                continue
            p = os.path.join(d, n)
            try:
                st = os.stat(p)
            except OSError:             # replaced meanwhile
                continue
            out[os.path.relpath(p, root)] = (st.st_size, st.st_mtime_ns)
    return out


def _translate(obj: Any, src: str, dst: str) -> Any:
    """``obj`` with every path under the folder ``src`` moved under ``dst``."""
    if isinstance(obj, dict):
        return {k: _translate(v, src, dst) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_translate(v, src, dst) for v in obj)
    if isinstance(obj, str) and (obj == src or obj.startswith(src + os.sep)):
        return dst + obj[len(src):]
    return obj


class _Sync:
    """A worker stage's put folders, copied to the storage: what changed since the last copy."""

    def __init__(self, fs, base: str, cache: str, folders: list[str], traffic: Traffic):
        self.fs, self.base, self.cache, self.folders, self.traffic = fs, base, cache, folders, traffic
        self.seen = {f: _local_files(os.path.join(cache, f)) for f in folders}
        self.lock = threading.Lock()

    def push(self, final: bool = False) -> None:
        with self.lock:
            for f in self.folders:
                now = _local_files(os.path.join(self.cache, f))
                for name, sig in sorted(now.items()):
                    if self.seen[f].get(name) != sig:
                        try:
                            n = _upload(self.fs, os.path.join(self.cache, f, name), f"{self.base}/{f}/{name}")
                        except FileNotFoundError:      # deleted while we copied: the next push decides
                            continue
                        self.traffic.add(written=n)
                if final:          # what the stage deleted (a finished training's resume file) goes too
                    for name in sorted(set(self.seen[f]) - set(now)):
                        try:
                            self.fs.delete_file(f"{self.base}/{f}/{name}")
                        except (FileNotFoundError, OSError):
                            pass
                self.seen[f] = now


@contextmanager
def staged(spec: dict | None, kwargs: dict):
    """A worker stage's files through the storage ``spec`` (``Storage.worker_spec``): yields the
    stage's arguments with the run folder's paths moved into this node's cache, and a function
    that turns the stage's output back into run-folder paths, adding the node's traffic. Its
    inputs are in the cache before the stage runs; its outputs are in the storage when the block
    ends without an error. ``spec`` None: the arguments as they are."""
    if spec is None:
        yield kwargs, lambda out: out
        return
    fs, base = open_filesystem(spec["uri"])
    base = base.rstrip("/")
    run_dir, cache = spec["run_dir"], cache_root(spec["uri"])
    traffic = Traffic()
    t0 = time.perf_counter()
    for rel in spec["get"]:
        for name, size in _remote_files(fs, f"{base}/{rel}").items():
            local = os.path.join(cache, rel, name) if name else os.path.join(cache, rel)
            if not (os.path.isfile(local) and os.path.getsize(local) == size):
                traffic.add(read=_download(fs, f"{base}/{rel}/{name}" if name else f"{base}/{rel}", local))
    for rel in spec["put"]:
        os.makedirs(os.path.join(cache, rel), exist_ok=True)
        if spec["resume"]:       # an earlier attempt's files, perhaps written on another node
            here = _local_files(os.path.join(cache, rel))
            remote = _remote_files(fs, f"{base}/{rel}")
            for name in set(here) - set(remote):   # a stale local copy the storage no longer has
                os.remove(os.path.join(cache, rel, name))
            for name, size in remote.items():
                if here.get(name, (None,))[0] != size:
                    traffic.add(read=_download(fs, f"{base}/{rel}/{name}", os.path.join(cache, rel, name)))
    get_s = time.perf_counter() - t0
    sync = _Sync(fs, base, cache, list(spec["put"]), traffic)
    stop = threading.Event()
    thread = None
    if spec["resume"] and spec["put"]:
        def loop():
            while not stop.wait(spec["sync_s"]):
                sync.push()
        thread = threading.Thread(target=loop, name="storage-sync", daemon=True)
        thread.start()

    def back(out: dict) -> dict:
        out = _translate(out, cache, run_dir)
        out["storage"] = {**traffic.to_dict(), "get_s": get_s, "put_s": put_s[0]}
        return out

    put_s = [0.0]
    try:
        yield _translate(kwargs, run_dir, cache), back
    finally:
        stop.set()
        if thread is not None:
            thread.join()
    t1 = time.perf_counter()
    sync.push(final=True)
    put_s[0] = time.perf_counter() - t1


def _one_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    return (lines[0] if lines else type(e).__name__)[:200]
