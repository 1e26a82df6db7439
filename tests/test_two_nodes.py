"""A sweep on a Ray cluster of separate nodes that share nothing but a storage folder.

On this one machine: a head node with no CPUs (the driver joins it with ``--address``; no stage
runs there) and worker nodes started with ``ray start`` as separate processes, each in its own
mount namespace (``unshare -m``) where the driver's run folder and every other node's cache are
empty tmpfs mounts: a worker can reach no stage file except through ``--storage``. The records
must equal those of the same sweep on one local node, the stages land on both worker nodes (the
records name their node), and the run folder receives records and reports only. The second test
SIGKILLs the node running the training mid-way: the training is retried on the other node, goes
on from the resume file the storage holds, and the sweep ends with the same records.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest
import yaml

from harness.sweep.store import record_equal_view
from tests.waits import SUBPROCESS_WAIT_S, SWEEP_TIMEOUT_S

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RAY = os.path.join(os.path.dirname(sys.executable), "ray")
ACT = {"steps": 150, "checkpoint_every": 75, "log_every": 1, "image_size": 32, "batch_size": 2, "chunk_size": 5,
       "num_threads": 1, "cameras": ["front"]}


def _can_unshare() -> bool:
    if not shutil.which("unshare"):
        return False
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "true"], capture_output=True)
    return r.returncode == 0


needs_namespaces = pytest.mark.skipif(not _can_unshare(), reason="needs mount namespaces (unshare -m, as root)")


def env(**extra) -> dict:
    return dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled", RAY_USAGE_STATS_ENABLED="0", **extra)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spec(out: str, seeds=(0, 1), expert: bool = True) -> dict:
    methods = [{"name": "act", "options": ACT}] + ([{"name": "expert"}] if expert else [])
    return {"name": "nodes", "output": out, "profile": "smoke", "retries": 2,
            "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": list(seeds), "variations": [{"cameras": ["front"]}],
                     "methods": methods},
            "evaluation": {"val_episodes": 2, "test_episodes": 2, "image_size": 32, "max_steps": 3, "shard_episodes": 1}}


def records(run_dir: str) -> dict[str, dict]:
    d = os.path.join(run_dir, "records")
    return {f[:-5]: json.load(open(os.path.join(d, f))) for f in sorted(os.listdir(d)) if f.endswith(".json")}


def sweep(path: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness", "sweep", path, "--no-progress", "--json", *extra], cwd=ROOT,
                          env=env(), capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)


class Cluster:
    """A head node without CPUs and worker nodes, each a ``ray start --block`` process group."""

    def __init__(self, base: str, hidden: list[str], head_cpus: int = 0, head_gpus: int = 0):
        self.base, self.hidden = base, hidden
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.procs: dict[str, subprocess.Popen] = {}
        self.manager_port: dict[str, int] = {}
        self.caches: dict[str, str] = {}
        # node death noticed within seconds, not Ray's default ~30 s
        self.head_env = env(RAY_health_check_period_ms="500", RAY_health_check_failure_threshold="4",
                            RAY_health_check_initial_delay_ms="0")
        tmp = tempfile.mkdtemp(prefix="rn", dir="/tmp")        # short: Ray's socket paths have a length limit
        self.tmp = tmp
        self.procs["head"] = subprocess.Popen(
            [RAY, "start", "--head", "--block", f"--port={self.port}", f"--num-cpus={head_cpus}",
             f"--num-gpus={head_gpus}", f"--temp-dir={tmp}/head",
             "--include-dashboard=false", "--disable-usage-stats", *self._ports()],
            cwd=ROOT, env=self.head_env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


    @staticmethod
    def _ports(manager: int | None = None) -> list[str]:
        return [f"--node-manager-port={manager or free_port()}", f"--object-manager-port={free_port()}",
                f"--dashboard-agent-listen-port={free_port()}", f"--dashboard-agent-grpc-port={free_port()}",
                f"--runtime-env-agent-port={free_port()}", f"--metrics-export-port={free_port()}"]

    def add_node(self, name: str, cache: str) -> None:
        """A worker node with one CPU in its own mount namespace: the driver's run folder and the
        other nodes' caches hidden under empty tmpfs mounts, its own cache a private tmpfs."""
        os.makedirs(cache, exist_ok=True)
        masks = " && ".join([*(f"mount -t tmpfs none {d}" for d in self.hidden), f"mkdir -p {cache}",
                             f"mount -t tmpfs none {cache}"])
        self.manager_port[name] = free_port()
        self.caches[name] = cache
        start = " ".join([RAY, "start", "--block", f"--address={self.address}", "--num-cpus=1",
                          f"--temp-dir={self.tmp}/{name}", "--disable-usage-stats", *self._ports(self.manager_port[name])])
        self.procs[name] = subprocess.Popen(
            ["unshare", "-m", "--propagation", "private", "sh", "-c", f"{masks} && exec {start}"],
            cwd=ROOT, env=env(HARNESS_STAGE_CACHE=cache, VOXACTB_RESUME_EVERY_S="0"),
            stdout=open(os.path.join(self.tmp, f"{name}.log"), "w"), stderr=subprocess.STDOUT, start_new_session=True)

    def _ask(self, code: str):
        """What a short driver of this cluster prints (JSON), None when it cannot say yet."""
        code = f"import json, ray; ray.init(address={self.address!r}, logging_level='ERROR', log_to_driver=False)\n{code}"
        r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env(), capture_output=True, text=True, timeout=120)
        return json.loads(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 and r.stdout.strip() else None

    def alive_nodes(self) -> list[dict]:
        return self._ask("print(json.dumps([{'id': n['NodeID'], 'cpus': n['Resources'].get('CPU', 0), "
                         "'port': n['NodeManagerPort']} for n in ray.nodes() if n['Alive']]))") or []

    def running_stage_nodes(self) -> list[str]:
        """The names of the nodes whose workers run a stage now: a Ray worker's process title is
        ``ray::<task>`` while it runs one, and its environment names its node's cache."""
        names = {v: k for k, v in self.caches.items()}
        out = []
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                title = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")[0].decode()
                if not title.startswith("ray::stage_task"):
                    continue
                env_vars = dict(kv.split("=", 1) for kv in open(f"/proc/{pid}/environ", "rb").read().decode().split("\0") if "=" in kv)
            except OSError:
                continue
            if env_vars.get("HARNESS_STAGE_CACHE") in names:
                out.append(names[env_vars["HARNESS_STAGE_CACHE"]])
        return out

    def wait_nodes(self, n: int) -> list[dict]:
        deadline = time.time() + SUBPROCESS_WAIT_S
        while time.time() < deadline:
            nodes = self.alive_nodes()
            if len(nodes) == n:
                return nodes
            time.sleep(1)
        logs = {name: open(os.path.join(self.tmp, f"{name}.log")).read()[-1500:] for name in self.manager_port}
        raise AssertionError(f"the cluster never had {n} alive nodes: {logs}")

    def kill(self, name: str) -> None:
        p = self.procs.pop(name)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)

    def close(self) -> None:
        for name in [n for n in self.procs if n != "head"] + ["head"]:
            p = self.procs.pop(name, None)
            if p is None:
                continue
            os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        shutil.rmtree(self.tmp, ignore_errors=True)


def comparable(recs: dict[str, dict]) -> dict[str, dict]:
    return {k: record_equal_view(v) for k, v in recs.items()}


def weights_sha256(path: str) -> str:
    """The SHA-256 of a safetensors file's tensor bytes, without its header (whose metadata names
    where a resumed training resumed)."""
    import hashlib
    import struct
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        f.seek(8 + n)
        return hashlib.sha256(f.read()).hexdigest()


def by_weights(recs: dict[str, dict], root: str) -> dict[str, dict]:
    """``recs`` with each checkpoint's file digest replaced by its weights' digest (the files under
    ``root``) and the training's ``resumed_at`` dropped: what a resumed training must still share
    with one that never stopped."""
    files = {c["sha256"]: weights_sha256(os.path.join(root, c["path"]))
             for r in recs.values() if r["stage"] == "train" for c in r["checkpoints"]}

    def swap(x):
        if isinstance(x, dict):
            return {k: swap(v) for k, v in x.items() if k != "resumed_at"}
        if isinstance(x, list):
            return [swap(v) for v in x]
        return files.get(x, x) if isinstance(x, str) else x
    return swap(recs)


def assert_same_records(got: dict[str, dict], want: dict[str, dict]) -> None:
    """``got == want`` record for record; a failure names the first record and fields that differ."""
    assert sorted(got) == sorted(want)
    for k in sorted(want):
        diff = {f: (got[k].get(f), want[k].get(f)) for f in set(got[k]) | set(want[k]) if got[k].get(f) != want[k].get(f)}
        assert not diff, f"{k}: {str(diff)[:2000]}"


@pytest.fixture(scope="module")
def one_node(tmp_path_factory):
    """The same sweep on one local Ray node, the run folder its own storage."""
    base = tmp_path_factory.mktemp("one")
    out = str(base / "run")
    p = base / "s.yaml"
    p.write_text(yaml.safe_dump(spec(out)))
    r = sweep(str(p), "--num-cpus", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    return {"records": records(out), "dir": out}


def _layout(tmp_path):
    driver, storage, caches = tmp_path / "driver", tmp_path / "storage", tmp_path / "caches"
    for d in (driver, storage, caches):
        d.mkdir()
    return str(driver), str(storage), str(caches)


@needs_namespaces
def test_stages_run_on_two_nodes_sharing_only_the_storage(one_node, tmp_path):
    driver, storage, caches = _layout(tmp_path)
    cluster = Cluster(str(tmp_path), hidden=[driver, caches])
    try:
        cluster.add_node("b", os.path.join(caches, "b"))
        cluster.add_node("c", os.path.join(caches, "c"))
        nodes = cluster.wait_nodes(3)
        workers = {n["id"] for n in nodes if n["cpus"] > 0}
        out = os.path.join(driver, "run")
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump(spec(out)))
        r = sweep(str(p), "--address", cluster.address, "--storage", storage)
        assert r.returncode == 0, r.stderr[-3000:]
        recs = records(out)
        assert_same_records(comparable(recs), comparable(one_node["records"]))
        ran_on = {k: v["node"] for k, v in recs.items() if "node" in v}
        assert set(ran_on.values()) == workers                     # both worker nodes, never the head
        kinds = {v["stage"] for v in recs.values() if "node" in v}
        assert {"demos", "train", "shard"} <= kinds
        # the stage files are in the storage, and the run folder has records and reports only
        train = [v for v in recs.values() if v["stage"] == "train"]
        assert train and all(os.path.isfile(os.path.join(storage, c["path"])) for t in train for c in t["checkpoints"])
        assert not os.path.exists(os.path.join(out, "checkpoints")) and not os.path.exists(os.path.join(out, "datasets"))
        moved = {}
        for v in recs.values():
            if "storage" in v:
                m = moved.setdefault(v["stage"], [0.0, 0.0, 0])
                m[0] += v["storage"]["read_mb"]
                m[1] += v["storage"]["written_mb"]
                m[2] += 1
        print("storage traffic per stage kind (stages, MB read, MB written):",
              {k: (n, round(rd, 3), round(wr, 3)) for k, (rd, wr, n) in sorted(moved.items())})
        name = {n["id"]: nm for n in nodes for nm, port in cluster.manager_port.items() if n["port"] == port}
        per_node: dict[str, dict[str, int]] = {}
        for v in recs.values():
            if "node" in v:
                k = per_node.setdefault(name.get(v["node"], v["node"][:8]), {})
                k[v["stage"]] = k.get(v["stage"], 0) + 1
        print("stages per node:", dict(sorted(per_node.items())))
        assert moved["train"][1] > 0 and moved["demos"][1] > 0 and moved["train"][0] > 0
    finally:
        cluster.close()


@needs_namespaces
def test_a_node_killed_during_a_training_and_the_training_resumes_on_another(one_node, tmp_path):
    driver, storage, caches = _layout(tmp_path)
    cluster = Cluster(str(tmp_path), hidden=[driver, caches])
    sweep_proc = None
    try:
        cluster.add_node("b", os.path.join(caches, "b"))
        cluster.add_node("c", os.path.join(caches, "c"))
        cluster.wait_nodes(3)
        out = os.path.join(driver, "run")
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump(spec(out, seeds=(0,), expert=False)))
        sweep_proc = subprocess.Popen([sys.executable, "-m", "harness", "sweep", str(p), "--no-progress", "--json",
                                       "--address", cluster.address, "--storage", storage, "--storage-sync", "0.2"],
                                      cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # the training has run long enough for a resume file to reach the storage
        deadline = time.time() + SUBPROCESS_WAIT_S
        resume = None
        while resume is None and time.time() < deadline and sweep_proc.poll() is None:
            for d, _, names in os.walk(os.path.join(storage, "checkpoints")):
                resume = next((os.path.join(d, n) for n in names if n.endswith("_resume.pt")), resume)
            time.sleep(0.1)
        assert resume is not None, "no resume file reached the storage"
        running = []
        while not running and time.time() < deadline:
            running = cluster.running_stage_nodes()
        (training_node,) = running                                 # the training, the only stage running
        cluster.kill(training_node)
        stdout, stderr = sweep_proc.communicate(timeout=SWEEP_TIMEOUT_S)
        assert sweep_proc.returncode == 0, stderr[-3000:]
        recs = records(out)
        (train,) = [v for v in recs.values() if v["stage"] == "train"]
        assert train["attempts"] >= 2                              # the dead node's attempt, then another
        resumed = train["training"]["resumed_at"]                  # went on from the storage's resume file
        assert len(resumed) == 1 and 0 < resumed[0] < ACT["steps"], resumed
        # the same records as the uninterrupted one-node run; a checkpoint written after the resume
        # names it in its header (so its file digest differs), its weights are the same bit for bit
        want = {k: v for k, v in one_node["records"].items() if v["cell"] == "act/open_drawer/d1/s0"}
        assert_same_records(comparable(by_weights(recs, storage)), comparable(by_weights(want, one_node["dir"])))
    finally:
        if sweep_proc is not None and sweep_proc.poll() is None:
            sweep_proc.kill()
        cluster.close()


@needs_namespaces
def test_the_sweep_stops_in_one_line_when_the_only_node_that_can_train_leaves(tmp_path):
    """Ray would queue the killed training's retry forever on a cluster left with no CPU: the
    sweep sees the node leave, checks what it still has to run against the nodes left, and stops
    with one line (exit 2), its finished stages recorded."""
    driver, storage, caches = _layout(tmp_path)
    cluster = Cluster(str(tmp_path), hidden=[driver, caches])
    sweep_proc = None
    try:
        cluster.add_node("b", os.path.join(caches, "b"))
        cluster.wait_nodes(2)
        out = os.path.join(driver, "run")
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump(spec(out, seeds=(0,), expert=False)))
        sweep_proc = subprocess.Popen([sys.executable, "-m", "harness", "sweep", str(p), "--no-progress",
                                       "--address", cluster.address, "--storage", storage, "--storage-sync", "0.2"],
                                      cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.time() + SUBPROCESS_WAIT_S
        while time.time() < deadline and sweep_proc.poll() is None and cluster.running_stage_nodes() != ["b"]:
            time.sleep(0.2)
        while time.time() < deadline and sweep_proc.poll() is None and not os.path.isdir(os.path.join(storage, "checkpoints")):
            time.sleep(0.2)                                        # the training, not the demos, is running
        cluster.kill("b")
        t = time.time()
        _, stderr = sweep_proc.communicate(timeout=SWEEP_TIMEOUT_S)
        waited = time.time() - t
        assert sweep_proc.returncode == 2, stderr[-3000:]
        (line,) = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
        assert line.startswith("error: resources.train: the train stages ask 1 CPUs, 0 GPUs; no node of the cluster "
                               "has that (1 node: 0 CPUs, 0 GPUs") and "after a node left the cluster" in line, line
        assert waited < 120, waited
        assert any(v["stage"] == "demos" for v in records(out).values())     # what finished is kept
    finally:
        if sweep_proc is not None and sweep_proc.poll() is None:
            sweep_proc.kill()
        cluster.close()


def test_trainings_take_gpu_slots_and_a_cuda_runner_never_runs_on_the_cpu(tmp_path):
    """A cluster with two logical GPUs (``ray start --num-gpus 2``; this machine has no CUDA):
    with ``resources.train.gpus=1`` each training holds one slot (its record names it), two
    trainings that run at once never hold the same one, and no other stage holds any. A runner
    configured for CUDA fails its stage with one line, whether Ray gave it no GPU or a GPU torch
    cannot see, rather than train on the CPU."""
    cluster = Cluster(str(tmp_path), hidden=[], head_cpus=2, head_gpus=2)
    try:
        cluster.wait_nodes(1)
        out = str(tmp_path / "run")
        doc = spec(out, seeds=(0, 1, 2), expert=False)
        doc["evaluation"] = {"val_episodes": 1, "test_episodes": 1, "image_size": 32, "max_steps": 3}
        doc["resources"] = {"train": {"cpus": 1, "gpus": 1}}
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump(doc))
        r = sweep(str(p), "--address", cluster.address)
        assert r.returncode == 0, r.stderr[-3000:]
        recs = list(records(out).values())
        trains = [v for v in recs if v["stage"] == "train"]
        assert len(trains) == 3 and all(len(v["gpus"]) == 1 and v["gpus"][0] in ("0", "1") for v in trains)
        for a in trains:
            for b in trains:
                overlap = a is not b and a["ran"][0] < b["ran"][1] and b["ran"][0] < a["ran"][1]
                assert not (overlap and a["gpus"] == b["gpus"]), (a["id"], b["id"], a["gpus"])
        assert all(v["gpus"] == [] for v in recs if v["stage"] != "train" and "gpus" in v)
        assert {v["stage"] for v in recs if "gpus" in v} >= {"demos", "train", "eval", "test"}
        assert any(a["ran"][0] < b["ran"][1] and b["ran"][0] < a["ran"][1] for a in trains for b in trains if a is not b)

        for gpus, why in ((0, "Ray assigned this stage no GPU"), (1, "torch sees no CUDA device here (GPUs Ray assigned: ")):
            doc = spec(str(tmp_path / f"cuda{gpus}"), seeds=(0,), expert=False)
            doc["grid"]["methods"][0]["options"] = {**ACT, "device": "cuda"}
            doc["resources"] = {"train": {"cpus": 1, "gpus": gpus}}
            p.write_text(yaml.safe_dump(doc))
            r = sweep(str(p), "--address", cluster.address)
            assert r.returncode == 1, r.stderr[-3000:]
            (failure,) = [json.load(open(os.path.join(tmp_path, f"cuda{gpus}", "failures", f)))
                          for f in os.listdir(os.path.join(tmp_path, f"cuda{gpus}", "failures"))]
            assert failure["stage"] == "train" and failure["attempts"] == 1
            assert failure["error"].startswith("RuntimeError: device cuda: " + why) and "\n" not in failure["error"]
    finally:
        cluster.close()
