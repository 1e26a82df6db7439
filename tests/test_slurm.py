"""scripts/slurm_sweep.sh on this machine, SLURM's commands stood in by shims: ``scontrol`` names
two nodes, ``srun -w NODE CMD`` runs CMD here (exec, so a signal reaches it) with that node's own
stage cache, ``sbatch`` notes that it was called. The script starts a Ray head and a worker, runs
the sweep through them with a storage, stops Ray however the sweep ends, and, when the sweep stops
at its time limit, resubmits itself; the same script run again resumes to the finished records.
The script is shellcheck-clean."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile

import pytest
import yaml

from tests.waits import SWEEP_TIMEOUT_S

pytestmark = [pytest.mark.integration, pytest.mark.slow]

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "slurm_sweep.sh")

SHIMS = {
    "scontrol": '#!/bin/sh\n[ "$1 $2" = "show hostnames" ] && printf "nodea\\nnodeb\\n"\n',
    "srun": """#!/bin/sh
node=
while [ $# -gt 0 ]; do
    case "$1" in
        -w) node=$2; shift 2 ;;
        --nodes=*|--ntasks=*) shift ;;
        *) break ;;
    esac
done
[ "$1" = hostname ] && { echo 127.0.0.1; exit 0; }
export HARNESS_STAGE_CACHE="$SHIM_CACHES/$node"
exec "$@"
""",
    "sbatch": '#!/bin/sh\necho "$@" >> "$SHIM_SBATCH_LOG"\n',
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ports(*names: str) -> str:
    return " ".join(f"--{n}={free_port()}" for n in names)


@pytest.fixture
def slurm(tmp_path):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for name, text in SHIMS.items():
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    ray_tmp = tempfile.mkdtemp(prefix="rs", dir="/tmp")      # short: Ray's socket paths have a length limit
    node_ports = ("node-manager-port", "object-manager-port", "dashboard-agent-listen-port",
                  "dashboard-agent-grpc-port", "runtime-env-agent-port", "metrics-export-port")
    env = dict(os.environ, PATH=f"{bin_dir}:{os.environ['PATH']}", PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled",
               SLURM_JOB_NODELIST="node[a-b]", SLURM_CPUS_PER_TASK="1", PYTHON=sys.executable,
               RAY_PORT=str(free_port()), PROFILE="smoke", STORAGE=str(tmp_path / "storage"),
               RUN_DIR=str(tmp_path / "run"), SHIM_CACHES=str(tmp_path / "caches"),
               SHIM_SBATCH_LOG=str(tmp_path / "sbatch.log"),
               RAY_HEAD_ARGS=f"--temp-dir={ray_tmp}/head --include-dashboard=false {ports(*node_ports)}",
               RAY_WORKER_ARGS=f"--temp-dir={ray_tmp}/b {ports(*node_ports)}")
    yield env, tmp_path, ray_tmp
    shutil.rmtree(ray_tmp, ignore_errors=True)


def ray_processes(ray_tmp: str) -> list[str]:
    """The command lines of live processes that name this test's Ray temp dir."""
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if ray_tmp in cmd:
            out.append(cmd)
    return out


def run_script(env: dict, **extra) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", SCRIPT], cwd=ROOT, env={**env, **extra}, capture_output=True, text=True,
                          timeout=SWEEP_TIMEOUT_S)


def test_the_slurm_script_is_shellcheck_clean():
    sc = os.path.join(os.path.dirname(sys.executable), "shellcheck")
    r = subprocess.run([sc, SCRIPT], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout


def test_the_slurm_script_runs_a_sweep_on_head_and_worker_stops_ray_and_resubmits_at_its_limit(slurm):
    env, tmp, ray_tmp = slurm
    doc = {"name": "slurm", "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0, 1, 2],
                                      "variations": [{"cameras": ["front"]}],
                                      "methods": [{"name": "tests.harness_helpers:SlowNoopRunner", "label": "slow",
                                                   "options": {"episode_sleep": 1.5}}]},
           "evaluation": {"val_episodes": 0, "test_episodes": 2, "image_size": 16, "shard_episodes": 0}}
    (tmp / "s.yaml").write_text(yaml.safe_dump(doc))
    env = {**env, "SWEEP": str(tmp / "s.yaml")}

    first = run_script(env, TIME_LIMIT="2s")           # stopped at its time limit: resubmitted
    assert first.returncode == 130, first.stdout[-2000:] + first.stderr[-3000:]
    assert "slurm_sweep: head nodea (127.0.0.1:" in first.stdout and "2 nodes, 1 CPUs and 0 GPUs each" in first.stdout
    assert "slurm_sweep: resubmitted" in first.stdout and "Ray stopped on 2 nodes" in first.stdout
    assert open(tmp / "sbatch.log").read().split() == ["--export=ALL", SCRIPT]
    assert not ray_processes(ray_tmp)                  # nothing of either node left running

    again = run_script(env, TIME_LIMIT="10m")          # the next allocation resumes to the end
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-3000:]
    assert "slurm_sweep: the sweep ended with exit code 0" in again.stdout and "Ray stopped on 2 nodes" in again.stdout
    assert open(tmp / "sbatch.log").read().split() == ["--export=ALL", SCRIPT]      # not resubmitted again
    recs = [json.load(open(os.path.join(tmp, "run", "records", f))) for f in os.listdir(tmp / "run" / "records")]
    tests = [r for r in recs if r["stage"] == "test"]
    assert len(tests) == 3 and all(len(r["episodes"]) == 2 for r in tests)
    assert len({r["node"] for r in recs if "node" in r}) == 2     # head and worker both ran stages
    assert not ray_processes(ray_tmp)
