"""``python -m harness bench sim|perception``: throughput figures, each beside a reference
measured in the same run (ManiSkill-style tables)."""
from __future__ import annotations

import tempfile
import time

import numpy as np


def _rate(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - t)


def bench_sim(quick: bool = False) -> dict:
    import pybullet as pb

    from tasks.demos import DemoSpec, record_demos
    from tasks.env import BimanualEnv
    from tasks.robot import HOME

    n = 10 if quick else 30
    rows = []
    env = BimanualEnv("open_drawer", seed=0, acting_arm="left")
    env.reset()
    s = env.scene
    phys = _rate(lambda: s.sim.step(1), n * 40)
    rows.append(("physics steps/s (240 Hz, both arms + cabinet)", phys, None, None))
    obs_fast = _rate(lambda: env.observe(), n)
    env.close()
    env_d = BimanualEnv("open_drawer", seed=0, acting_arm="left", detailed_visuals=True)
    env_d.reset()
    obs_detail = _rate(lambda: env_d.observe(), max(3, n // 3))
    env_d.close()
    rows.append(("3-camera 128x128 observations/s", obs_fast, obs_detail, "pybullet_data's detailed visual meshes"))
    env = BimanualEnv("open_drawer", seed=0, acting_arm="left")
    env.reset()
    kin = env.scene.arms["left"].kin
    target = kin.fk(HOME)
    rng = np.random.default_rng(0)
    goals = [(target[0] + rng.uniform(-0.1, 0.1, 3), target[1]) for _ in range(n * 10)]
    it = iter(goals)
    ik_ours = _rate(lambda: kin.ik(*next(it), HOME), len(goals))
    it2 = iter(goals)
    ik_raw = _rate(lambda: pb.calculateInverseKinematics(kin.robot, 11, list(next(it2)[0]), physicsClientId=kin.client),
                   len(goals))
    rows.append(("IK solves/s (verified, <2 mm)", ik_ours, ik_raw, "one raw pybullet IK call, unverified"))
    env.close()
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        k = 1 if quick else 2
        record_demos(DemoSpec(task="open_drawer", num=k), d, progress=False)
        per_demo = (time.perf_counter() - t) / k
        t = time.perf_counter()
        env = BimanualEnv("open_drawer", seed=0, acting_arm="left")
        env.reset()
        from tasks.env import run_expert
        run_expert(env)
        env.close()
        expert_only = time.perf_counter() - t
    rows.append(("seconds per recorded demo (open_drawer, 3 cameras)", per_demo, expert_only,
                 "the same expert episode without recording"))
    return {"what": "sim", "rows": [dict(metric=m, value=v, reference=r, reference_is=ri) for m, v, r, ri in rows],
            "target": ">= 40 three-camera 128x128 observations/s on one core"}


def bench_perception(quick: bool = False) -> dict:
    import torch

    from methods.perception.bench import bench_voxelize
    torch.set_num_threads(1)
    r = bench_voxelize(repeats=5 if quick else 20)
    return {"what": "perception", "raw": r, "rows": _perception_rows(r),
            "target": "50^3 voxelization under 5 ms on one CPU core"}


def _perception_rows(r: dict) -> list[dict]:
    ref = "plain numpy, same run"
    rows = [dict(metric="fuse 3 x 128 x 128 RGB-D into a world cloud (ms)", value=r["fuse_ms"]["torch"],
                 reference=r["fuse_ms"]["numpy"], reference_is=ref)]
    for v, d in r["sizes"].items():
        rows.append(dict(metric=f"voxelize into {v}^3 (ms)", value=d["voxelize_ms"]["torch"],
                         reference=d["voxelize_ms"]["numpy"], reference_is=ref))
        rows.append(dict(metric=f"fuse + voxelize {v}^3 (ms)", value=d["total_ms"]["torch"],
                         reference=d["total_ms"]["numpy"], reference_is=ref))
    return rows


def run(what: str, quick: bool = False) -> dict:
    return {"sim": bench_sim, "perception": bench_perception}[what](quick)


def format_table(res: dict) -> str:
    lines = [f"{'metric':<55} {'ours':>10} {'reference':>10}  reference is"]
    for r in res["rows"]:
        ref = "" if r["reference"] is None else f"{r['reference']:.3g}"
        lines.append(f"{r['metric']:<55} {r['value']:>10.3g} {ref:>10}  {r['reference_is'] or ''}")
    lines.append(f"target: {res['target']}")
    return "\n".join(lines)
