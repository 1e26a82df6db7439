#!/usr/bin/env bash
# A sweep on a SLURM allocation, as Ray's SLURM guide lays a cluster out: the Ray head on the
# allocation's first node, a Ray worker on each of the others, then `harness sweep --address`
# from the head's node. The sweep stops itself before the allocation ends (TIME_LIMIT) and this
# script resubmits itself (RESUBMIT=1) so the next allocation resumes from the records.
#
#   sbatch --nodes=4 --gpus-per-node=1 --cpus-per-task=16 --time=24:00:00 \
#       --export=ALL,SWEEP=sweeps/table1.yaml,PROFILE=paper,STORAGE=/shared/voxactb-table1 \
#       scripts/slurm_sweep.sh
#
# SWEEP      the sweep file (required); PROFILE the profile (default paper)
# RUN_DIR    the run folder, on the head's node (default runs/<sweep file's name>-slurm)
# STORAGE    where stage files live between stages (a folder every node mounts, s3://..., gs://...;
#            default: the run folder, which then must be on a filesystem every node mounts)
# TIME_LIMIT the sweep's own limit, below the allocation's (default 23h30m)
# RESUBMIT   1: when the sweep stopped at its time limit, sbatch this script again (default 1)
# PYTHON     the interpreter with the project installed (default .venv/bin/python)
# RAY_PORT   the head's port (default 6379); RAY_HEAD_ARGS / RAY_WORKER_ARGS: more `ray start` flags
# OVERRIDES  dotted overrides for the sweep, space-separated, none holding a space (e.g. "grid.seeds=[0,1]")
#
#SBATCH --job-name=voxactb-sweep
#SBATCH --exclusive
#SBATCH --tasks-per-node=1
#SBATCH --output=slurm-%j.log

set -euo pipefail

: "${SWEEP:?set SWEEP to a sweep file, e.g. sweeps/table1.yaml}"
PROFILE=${PROFILE:-paper}
PYTHON=${PYTHON:-.venv/bin/python}
RAY=${RAY:-$(dirname "$PYTHON")/ray}
RAY_PORT=${RAY_PORT:-6379}
TIME_LIMIT=${TIME_LIMIT:-23h30m}
RESUBMIT=${RESUBMIT:-1}
RUN_DIR=${RUN_DIR:-runs/$(basename "$SWEEP" .yaml)-slurm}
CPUS=${SLURM_CPUS_PER_TASK:-1}
GPUS=${SLURM_GPUS_PER_NODE:-0}
GPUS=${GPUS##*:}        # "a100:2" -> 2

mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
head_node=${nodes[0]}
head_ip=$(srun --nodes=1 --ntasks=1 -w "$head_node" hostname --ip-address | awk '{print $1}')
address="$head_ip:$RAY_PORT"
echo "slurm_sweep: head $head_node ($address), ${#nodes[@]} nodes, $CPUS CPUs and $GPUS GPUs each"

read -r -a head_args <<< "${RAY_HEAD_ARGS:-}"
read -r -a worker_args <<< "${RAY_WORKER_ARGS:-}"
read -r -a overrides <<< "${OVERRIDES:-}"

pids=()
# shellcheck disable=SC2317  # called by the EXIT trap
stop_ray() {
    # the srun steps end when their `ray start --block` does: stop them all, then wait
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    for pid in "${pids[@]}"; do wait "$pid" 2>/dev/null || true; done
    echo "slurm_sweep: Ray stopped on ${#nodes[@]} nodes"
}
trap stop_ray EXIT

srun --nodes=1 --ntasks=1 -w "$head_node" "$RAY" start --head --block --node-ip-address="$head_ip" \
    --port="$RAY_PORT" --num-cpus="$CPUS" --num-gpus="$GPUS" --disable-usage-stats "${head_args[@]}" &
pids+=($!)

# the head answers before the workers join it
for _ in $(seq 1 120); do
    if "$RAY" status --address "$address" >/dev/null 2>&1; then break; fi
    sleep 1
done
"$RAY" status --address "$address" >/dev/null 2>&1 || { echo "slurm_sweep: the Ray head never came up" >&2; exit 1; }

for node in "${nodes[@]:1}"; do
    srun --nodes=1 --ntasks=1 -w "$node" "$RAY" start --block --address="$address" \
        --num-cpus="$CPUS" --num-gpus="$GPUS" --disable-usage-stats "${worker_args[@]}" &
    pids+=($!)
done

storage_args=()
if [[ -n "${STORAGE:-}" ]]; then storage_args=(--storage "$STORAGE"); fi
set +e
"$PYTHON" -m harness sweep "$SWEEP" "${overrides[@]}" --profile "$PROFILE" --address "$address" --out "$RUN_DIR" \
    --time-limit "$TIME_LIMIT" --no-progress "${storage_args[@]}"
rc=$?
set -e
echo "slurm_sweep: the sweep ended with exit code $rc"
if [[ $rc -eq 130 && "$RESUBMIT" == 1 ]]; then
    # stopped at its time limit: the next allocation resumes from the records (and resume files)
    sbatch --export=ALL "$0"
    echo "slurm_sweep: resubmitted $0 to resume"
fi
exit "$rc"
