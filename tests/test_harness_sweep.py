"""Sweeps on a real local Ray with the real simulator: expected success rates, the coordinate
search end to end, sharded evaluations recording what unsharded ones do, a worker that crashes
(retried, then failed while the others finish), and a driver SIGKILLed mid-run (with evaluations
half-sharded) whose rerun ends with exactly the records of an uninterrupted run."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
import yaml

from harness.sweep.store import record_equal_view
from tests.waits import SUBPROCESS_WAIT_S, SWEEP_TIMEOUT_S

pytestmark = [pytest.mark.integration, pytest.mark.slow]   # real Ray sweeps, each tens of seconds

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOY = "tests.harness_helpers:ToyTwoPolicyRunner"


def spec(out: str, name: str = "hs") -> dict:
    return {
        "name": name,
        "grid": {
            "tasks": ["open_drawer"],
            "methods": [
                {"name": "expert"},
                {"name": "noop", "options": {"steps": 5}},
                {"name": TOY, "label": "toy2"},
                {"name": "tests.harness_helpers:SlowNoopRunner", "label": "slow", "options": {"episode_sleep": 0.4}},
            ],
            "demos": [1],
            "seeds": [0, 1],
            "variations": [{"cameras": ["front"]}],
        },
        # 2 episodes a stage: each validation evaluation runs as 5 shards, each test as 2 (2 + 1 episodes)
        "evaluation": {"val_episodes": 10, "test_episodes": 3, "image_size": 16, "shard_episodes": 2},
        "retries": 1,
        "output": out,
    }


def sweep_cmd(path: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "harness", "sweep", path, "--num-cpus", "2", "--no-progress", *extra]


def env():
    return dict(os.environ, PYTHONPATH=ROOT, RAY_AUTH_MODE="disabled")


def run(path: str, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(sweep_cmd(path, *extra), cwd=ROOT, env=env(), capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)


def records(run_dir: str) -> dict[str, dict]:
    d = os.path.join(run_dir, "records")
    return {f[:-5]: json.load(open(os.path.join(d, f))) for f in sorted(os.listdir(d)) if f.endswith(".json")}


def orphan_shards(names) -> set[str]:
    """Shard records (``shard-<evaluation id>-<start>-<stop>``) whose evaluation has no record yet."""
    ids = {n[:-5] for n in names if n.endswith(".json")}
    return {i for i in ids if i.startswith("shard-") and i[len("shard-"):].rsplit("-", 2)[0] not in ids}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    base = tmp_path_factory.mktemp("ref")
    out = str(base / "run")
    p = base / "s.yaml"
    p.write_text(yaml.safe_dump(spec(out)))
    r = run(str(p), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    return {"dir": out, "summary": json.loads(r.stdout), "stderr": r.stderr}


def test_expected_success_rates_and_the_coordinate_search(reference):
    df = pd.read_parquet(os.path.join(reference["dir"], "results", "results.parquet"))
    rate = df.groupby("method")["success"].mean().to_dict()
    assert rate == {"expert": 100.0, "noop": 0.0, "toy2": 100.0, "slow": 0.0}
    assert len(df) == 6 and set(df["seed"]) == {0, 1} and (df["split"] == "test").all() and (df["episodes"] == 3).all()
    # expert and noop train nothing and the seed changes nothing they do: one evaluation each, at
    # the first seed; slow (seeded = True) and the trained toy2 run at both
    assert df.groupby("method")["seed"].apply(sorted).to_dict() == {"expert": [0], "noop": [0], "toy2": [0, 1],
                                                                    "slow": [0, 1]}
    # the reports read this file as it is
    from reports.results import load_results
    long = load_results(reference["dir"])
    # the 6 rows, plus each training-free method's (its runner says it trains nothing: expert,
    # noop, slow) copied into Table 1's 10- and 100-demo columns; the trained toy2 is not copied
    copies = long[long["demos"] != 1]
    assert len(long) == 6 + (1 + 1 + 2) * 2 and set(copies["method"]) == {"expert", "noop", "slow"}
    assert sorted(set(copies["demos"])) == [10, 100]
    # toy2's known optimum (tests/harness_helpers.QUALITY): acting step 2, stabilizing step 2,
    # found with 3 + 3 - 1 validation evaluations per cell, each recorded
    recs = records(reference["dir"])
    sels = [r for r in recs.values() if r["stage"] == "select"]
    assert len(sels) == 2
    for s in sels:
        assert {p: c["step"] for p, c in s["chosen"].items()} == {"acting": 2, "stabilizing": 2}
        assert s["evaluations_requested"] == 5 and s["best_score"] == pytest.approx(0.9)
    # each toy2 row carries its selection's validation score (%), a method that selects nothing none
    scores = df.set_index(["method", "seed"])["val_score"]
    assert scores.loc["toy2"].tolist() == pytest.approx([90.0, 90.0]) and scores.drop("toy2").isna().all()
    assert sum(r["stage"] == "eval" and r["split"] == "val" for r in recs.values()) == 10
    # every evaluation ran as shards (5 per validation evaluation, 2 per test), merged in episode order
    shards = [r for r in recs.values() if r["stage"] == "shard"]
    assert len(shards) == 10 * 5 + 2 * sum(r["stage"] == "test" for r in recs.values())
    for r in recs.values():
        if r["stage"] in ("eval", "test"):
            parts = [recs[i] for i in r["shards"]]
            assert [p["episode_range"] for p in parts] == ([[0, 2], [2, 4], [4, 6], [6, 8], [8, 10]]
                                                           if r["split"] == "val" else [[0, 2], [2, 3]])
            assert [e for p in parts for e in p["episodes"]] == r["episodes"] and all(p["of"] == r["id"] for p in parts)
    ck = pd.read_parquet(os.path.join(reference["dir"], "results", "checkpoints.parquet"))
    assert set(ck["policy"]) == {"acting", "stabilizing"} and len(ck) == 12
    # one shared dataset for both toy2 cells, and provenance in every record
    assert sum(r["stage"] == "demos" for r in recs.values()) == 1
    for r in recs.values():
        assert r["git_commit"] and r["versions"]["ray"] and r["config_hash"] and "wall_s" in r
    assert reference["summary"]["cells"]["done"] == 6 and reference["summary"]["stages_run"] == len(recs)
    # the written summary names paths inside the run folder relative to it, none of this machine's
    written = open(os.path.join(reference["dir"], "summary.json")).read()
    assert os.path.abspath(reference["dir"]) not in written
    assert json.loads(written)["results"] == os.path.join("results", "results.parquet")
    live = json.load(open(os.path.join(reference["dir"], "status.json")))    # what `status` and the view show
    assert live["final"] and live["cells"]["done"] == 6 and live["stages"]["test"]["done"] == 6
    assert live["stages"]["shard"] == {"total": 12, "done": 12, "running": 0, "waiting": 0, "failed": 0,
                                       "steps": []}                                         # the tests' shards
    st = subprocess.run([sys.executable, "-m", "harness", "status", reference["dir"], "--json"], cwd=ROOT, env=env(),
                        capture_output=True, text=True, timeout=SUBPROCESS_WAIT_S)
    st = json.loads(st.stdout)
    assert st["stages"]["shard"]["done"] == 12 and st["stages"]["test"]["done"] == 6
    assert st["evaluations_recorded"] == 10 and st["evaluation_shards_recorded"] == 50
    # a rerun resumes: nothing runs again
    r = run(os.path.join(os.path.dirname(reference["dir"]), "s.yaml"), "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["stages_run"] == 0
    assert records(reference["dir"]).keys() == recs.keys()


def test_records_carry_tags_config_versions_and_the_tree_state(reference):
    from harness.sweep.provenance import stage_versions
    recs = records(reference["dir"])
    for r in recs.values():
        assert r["record_version"] == 2 and "git_dirty" in r and r["method"]
        if r["stage"] == "demos":
            assert r["code_versions"] == stage_versions("demos", ("open_drawer",))
            continue
        # the runner's tags and its full resolved config, not only a hash of it
        assert isinstance(r["tags"], dict) and isinstance(r["config"], dict) and "seed" in r["config"]
        assert r["code_versions"] == stage_versions(r["stage"], ("open_drawer",), r["method"],
                                                    trains=r["method"] == TOY)
        if r["stage"] in ("eval", "test", "shard"):
            assert sum(r["failures"].values()) == len(r["episodes"])
            # the waypoint misses: per role, a distance for each of the expert's waypoints (open_drawer:
            # 3 acting, 2 stabilizing)
            assert all({k: len(v) for k, v in e["waypoint_miss"].items()} == {"acting": 3, "stabilizing": 2}
                       for e in r["episodes"])
    noop = next(r for r in recs.values() if r["stage"] == "test" and r["method"] == "noop")
    assert noop["config"]["steps"] == 5
    # arms at rest stay tens of centimetres from every waypoint of the expert
    assert all(d > 0.1 for e in noop["episodes"] for v in e["waypoint_miss"].values() for d in v)
    df = pd.read_parquet(os.path.join(reference["dir"], "results", "results.parquet"))
    for _, row in df.iterrows():
        fails = json.loads(row["failures"])
        assert sum(fails.values()) == row["episodes"]
        assert ("success" in fails) == (row["success"] > 0)
        assert isinstance(json.loads(row["tags"]), dict) and row["git_commits"] and "git_dirty" in row
        miss = json.loads(row["waypoint_miss"])        # per role, the median per waypoint
        assert {k: len(v) for k, v in miss.items()} == {"acting": 3, "stabilizing": 2}
    # a toy2 cell's provenance spans its demos, trainings, selection and validation evaluations
    toy = df[df["method"] == "toy2"].iloc[0]
    assert toy["git_commits"] == recs[toy["record"]]["git_commit"]


def test_status_lists_stale_records_and_the_report_marks_two_code_versions(reference, tmp_path):
    import shutil
    run_dir = str(tmp_path / "run")
    shutil.copytree(reference["dir"], run_dir, ignore=shutil.ignore_patterns("ray_tmp*", "report"))
    recs = records(run_dir)
    old = next(sid for sid, r in recs.items() if r["stage"] == "train")
    gone = next(sid for sid, r in recs.items() if r["stage"] == "test" and r["method"] == "noop")
    test_id = next(sid for sid, r in recs.items() if r["stage"] == "test" and r["method"] == "expert" and "/s0" in r["cell"])
    for sid, edit in ((old, lambda r: r["code_versions"]["tasks"].update(open_drawer=-1)),
                      (gone, lambda r: r.pop("code_versions")),
                      (test_id, lambda r: r.update(git_commit="0" * 40))):
        p = os.path.join(run_dir, "records", sid + ".json")
        r = json.load(open(p))
        edit(r)
        json.dump(r, open(p, "w"))
    st = subprocess.run([sys.executable, "-m", "harness", "status", run_dir, "--json", "--rebuild"], cwd=ROOT,
                        env=env(), capture_output=True, text=True, timeout=120)
    assert st.returncode == 0, st.stderr[-2000:]
    stale = json.loads(st.stdout)["stale"]
    assert set(stale) == {old, gone}
    assert "task open_drawer v-1 -> v" in stale[old] and "no code versions" in stale[gone]
    txt = subprocess.run([sys.executable, "-m", "harness", "status", run_dir], cwd=ROOT, env=env(),
                         capture_output=True, text=True, timeout=120)
    assert f"stale {old}: task open_drawer" in txt.stdout
    rep = subprocess.run([sys.executable, "-m", "harness", "report", run_dir, "--no-pdf"], cwd=ROOT, env=env(),
                         capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr[-2000:]
    warn = [ln for ln in rep.stderr.splitlines() if ln.startswith("warning:")]
    # the edited training's cell holds task open_drawer at two versions now: marked, saying so (the
    # tables' marks: tests/test_reports.py); the expert cell of seed 0, its records from two commits
    # of one code, is not (a resumed or merged sweep's normal state), unless the tree is dirty
    trained = recs[old]["cell"].split("/")[0]
    assert any(f"/{trained}/open_drawer/" in ln and "task open_drawer at v-1 and v" in ln for ln in warn), rep.stderr
    assert all("uncommitted changes" in ln and "commits" not in ln.replace("uncommitted", "")
               for ln in warn if "/expert/open_drawer/" in ln), rep.stderr


def test_driver_sigkill_then_rerun_equals_uninterrupted(reference, tmp_path):
    out = str(tmp_path / "run")
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(spec(out)))
    proc = subprocess.Popen(sweep_cmd(str(p)), cwd=ROOT, env=env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    rec_dir = os.path.join(out, "records")
    deadline = time.time() + SUBPROCESS_WAIT_S
    while time.time() < deadline and proc.poll() is None:
        names = os.listdir(rec_dir) if os.path.isdir(rec_dir) else []
        if len([f for f in names if f.endswith(".json")]) >= 4 and orphan_shards(names):
            break                                   # mid-run, with an evaluation's shards part done
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {f: open(os.path.join(rec_dir, f), "rb").read() for f in os.listdir(rec_dir) if f.endswith(".json")}
    ref = records(reference["dir"])
    assert 4 <= len(before) < len(ref), "the kill should land mid-run"
    assert orphan_shards(before), "the kill should land between an evaluation's shards"
    r = run(str(p), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout)
    after = records(out)
    assert after.keys() == ref.keys()                                   # nothing lost, nothing extra
    for sid in ref:
        assert record_equal_view(after[sid]) == record_equal_view(ref[sid]), sid
    for f, data in before.items():                                      # nothing that finished ran again
        assert open(os.path.join(rec_dir, f), "rb").read() == data
    assert summary["stages_run"] == len(ref) - len(before)
    cols = ["table", "method", "task", "demos", "variant", "seed", "success", "cell", "checkpoints"]
    a = pd.read_parquet(os.path.join(out, "results", "results.parquet"))[cols].sort_values("cell").reset_index(drop=True)
    b = pd.read_parquet(os.path.join(reference["dir"], "results", "results.parquet"))[cols].sort_values("cell").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)


def test_a_folder_of_records_only_records_the_demos_and_trains_again_where_a_stage_needs_them(reference, tmp_path):
    """A run folder seeded with records and no files (a clone's ``results/<sweep>/records``): a
    cell whose selection and test are still to run records its demos and trains its policies
    again (the records say they are done, the files are gone), to the same records; a finished
    cell trains nothing."""
    import shutil
    out = str(tmp_path / "run")
    shutil.copytree(reference["dir"], out, ignore=shutil.ignore_patterns("ray_tmp*", "datasets", "checkpoints"))
    ref = records(reference["dir"])
    cell = "toy2/open_drawer/d1/s1"
    gone = {sid for sid, r in ref.items() if r.get("cell") == cell and r["stage"] not in ("demos", "train")}
    gone |= {sid for sid, r in ref.items() if r["stage"] == "shard" and r.get("of") in gone}
    assert any(ref[sid]["stage"] == "select" for sid in gone)
    for sid in gone:
        os.remove(os.path.join(out, "records", sid + ".json"))
    doc = spec(out)
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p), "--json")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    trains = {sid for sid, rec in ref.items() if rec["stage"] == "train" and rec["cell"] == cell}
    demos = {sid for sid, rec in ref.items() if rec["stage"] == "demos"}
    assert len(trains) == 2 and len(demos) == 1
    assert json.loads(r.stdout)["stages_run"] == len(gone) + len(trains) + len(demos)
    assert r.stderr.count("is recorded but its files are not in the run folder") == 3, r.stderr[-3000:]
    after = records(out)
    assert after.keys() == ref.keys()
    # the same records; the shared demos are the plan's first cell's (s0) though s1 recorded them again
    for sid in gone | trains | demos:
        assert record_equal_view(after[sid]) == record_equal_view(ref[sid]), sid
    # the same demos: every array of the HDF5 file as the first recording wrote it
    import h5py
    import numpy as np
    path = ref[next(iter(demos))]["dataset"]
    with h5py.File(os.path.join(reference["dir"], path)) as a, h5py.File(os.path.join(out, path)) as b:
        names: list[str] = []
        a.visit(lambda n: names.append(n) if isinstance(a[n], h5py.Dataset) else None)
        assert names and all(np.array_equal(a[n][()], b[n][()]) for n in names)
    # the finished cell's policies were not trained again: only the redone cell's checkpoints exist
    assert sorted(os.listdir(os.path.join(out, "checkpoints"))) == sorted(trains)


def test_sharded_and_unsharded_runs_record_the_same_episodes(reference, tmp_path):
    out = str(tmp_path / "run")
    doc = spec(out)
    doc["evaluation"]["shard_episodes"] = 0                  # one stage per evaluation
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    plain, sharded = records(out), records(reference["dir"])
    assert not any(r["stage"] == "shard" for r in plain.values())
    assert plain.keys() == {i for i, r in sharded.items() if r["stage"] != "shard"}   # the same ids
    for sid, rec in plain.items():
        merged = {k: v for k, v in record_equal_view(sharded[sid]).items() if k != "shards"}
        assert record_equal_view(rec) == merged, sid
    for name in ("results", "checkpoints", "evaluations"):
        # git_dirty_stages names the stages made from an uncommitted tree, shards included: in a
        # checkout with local changes the sharded run lists stages the plain one does not have
        a = pd.read_parquet(os.path.join(out, "results", f"{name}.parquet")).drop(columns="git_dirty_stages", errors="ignore")
        b = pd.read_parquet(os.path.join(reference["dir"], "results", f"{name}.parquet")).drop(columns="git_dirty_stages", errors="ignore")
        pd.testing.assert_frame_equal(a, b, check_like=True)


def test_a_crashing_worker_is_retried_then_failed_while_the_others_finish(tmp_path):
    out = str(tmp_path / "run")
    doc = spec(out, "crash")
    doc["grid"]["methods"] = [
        {"name": "expert"},
        {"name": "tests.harness_helpers:CrashRunner", "label": "crash"},
        {"name": "tests.harness_helpers:CrashRunner", "label": "crash_exit", "options": {"how": "exit"}},
        {"name": "tests.harness_helpers:CrashRunner", "label": "crash_raise", "options": {"how": "raise"}},
    ]
    doc["grid"]["seeds"] = [0]
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p), "--json")
    assert r.returncode == 1, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["cells"]["done"] == 1 and s["cells"]["failed"] == 3
    assert set(s["failed_cells"]) == {"crash/open_drawer/d1/s0", "crash_exit/open_drawer/d1/s0",
                                      "crash_raise/open_drawer/d1/s0"}
    for err in s["failed_stages"].values():
        assert "worker died 2 times (1 retries)" in err or "RuntimeError: crash runner raised" in err
    shards = [json.load(open(os.path.join(out, "failures", f))) for f in os.listdir(os.path.join(out, "failures"))
              if f.startswith("shard-")]
    died = [f for f in shards if not f["cell"].startswith("crash_raise/")]
    raised = [f for f in shards if f["cell"].startswith("crash_raise/")]
    assert len(died) == 4 and len(raised) == 2   # 3 test episodes run as shards of 2 + 1
    for f in died:     # a dead worker: retried once, every attempt's error kept
        assert f["attempts"] == 2 and len(f["errors"]) == 2 and f["error"].startswith("worker died 2 times")
    for f in raised:   # the stage's own Python error: not retried; its one-line error and the traceback kept
        assert f["attempts"] == 1 and f["error"].startswith("RuntimeError: crash runner raised in episode seed")
        assert "\n" not in f["error"] and "crash runner raised" in f["traceback"]
    df = pd.read_parquet(os.path.join(out, "results", "results.parquet"))
    assert df[["method", "success"]].values.tolist() == [["expert", 100.0]]
    st = subprocess.run([sys.executable, "-m", "harness", "status", out], cwd=ROOT, env=env(), capture_output=True,
                        text=True, timeout=SUBPROCESS_WAIT_S)
    assert st.returncode == 0 and "3 failed" in st.stdout and "worker died" in st.stdout, st.stdout


def test_a_sweep_joins_an_existing_cluster_with_address(tmp_path):
    """``--address`` joins a Ray cluster started outside the harness (here a head node on this
    machine, ``ray start --head --block``) instead of starting a local one; the cluster outlives
    the sweep."""
    import shutil
    import socket
    import tempfile

    ray_bin = os.path.join(os.path.dirname(sys.executable), "ray")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    tmp = tempfile.mkdtemp(prefix="rh", dir="/tmp")     # short: Ray's socket paths have a length limit
    head = subprocess.Popen([ray_bin, "start", "--head", "--block", f"--port={port}", "--num-cpus=2",
                             f"--temp-dir={tmp}", "--include-dashboard=false", "--disable-usage-stats"],
                            cwd=ROOT, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        out = str(tmp_path / "run")
        doc = spec(out, "addr")
        doc["grid"]["methods"] = [{"name": "expert"}, {"name": "noop", "options": {"steps": 5}}]
        doc["grid"]["seeds"] = [0]
        doc["evaluation"] = {"val_episodes": 0, "test_episodes": 2, "image_size": 16}
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump(doc))
        deadline = time.time() + SUBPROCESS_WAIT_S   # the head node may start slowly on a loaded machine
        while True:
            r = subprocess.run([sys.executable, "-m", "harness", "sweep", str(p), "--address", f"127.0.0.1:{port}",
                                "--no-progress", "--json"], cwd=ROOT, env=env(), capture_output=True, text=True,
                               timeout=300)
            if r.returncode == 0 or time.time() > deadline or "connect" not in r.stderr.lower():
                break
            time.sleep(2)                                # the head node is still starting
        assert r.returncode == 0, r.stderr[-3000:]
        df = pd.read_parquet(os.path.join(out, "results", "results.parquet"))
        assert df.groupby("method")["success"].mean().to_dict() == {"expert": 100.0, "noop": 0.0}
        assert json.loads(r.stdout)["cells"]["done"] == 2
        assert not os.path.exists(os.path.join(out, "ray_tmp")) and not os.path.exists(os.path.join(out, "ray_tmp.txt"))
        assert head.poll() is None                             # the cluster is still up
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
        shutil.rmtree(tmp, ignore_errors=True)


def test_collect_merges_run_folders_into_the_uninterrupted_results(reference, tmp_path):
    """Records split over two run folders (chunks run on two machines), merged by --collect into a
    third: the same records and results tables as the single run, nothing run, and no record of
    another sweep; a half merge reports the cells it lacks."""
    ref = os.path.join(reference["dir"], "records")
    names = sorted(f for f in os.listdir(ref) if f.endswith(".json"))
    halves = [tmp_path / "a", tmp_path / "b"]
    for i, name in enumerate(names):
        d = halves[i % 2] / "records"
        d.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(open(os.path.join(ref, name), "rb").read())
    (halves[1] / "records" / "train-of-another-sweep.json").write_text(json.dumps({"stage": "train"}))
    out = str(tmp_path / "merged")
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(spec(out)))

    half = run(str(p), "--collect", "--merge", str(halves[0]), "--out", str(tmp_path / "half"), "--json")
    assert half.returncode == 0, half.stderr[-3000:]
    hs = json.loads(half.stdout)
    assert hs["stages_run"] == 0 and hs["merged"]["copied"] == len(names[::2])
    assert hs["cells"]["done"] < reference["summary"]["cells"]["done"]

    r = run(str(p), "--collect", "--merge", str(halves[0]), "--merge", str(halves[1]), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["stages_run"] == 0 and s["merged"] == {"from": 2, "copied": len(names), "already_present": 0}
    assert s["cells"] == reference["summary"]["cells"]
    assert s["selection_cost"] == reference["summary"]["selection_cost"]
    assert records(out) == records(reference["dir"])
    for name in ("results", "checkpoints", "evaluations"):
        # git_dirty_stages names the stages made from an uncommitted tree, shards included: in a
        # checkout with local changes the sharded run lists stages the plain one does not have
        a = pd.read_parquet(os.path.join(out, "results", f"{name}.parquet")).drop(columns="git_dirty_stages", errors="ignore")
        b = pd.read_parquet(os.path.join(reference["dir"], "results", f"{name}.parquet")).drop(columns="git_dirty_stages", errors="ignore")
        pd.testing.assert_frame_equal(a, b, check_like=True)
    assert json.load(open(os.path.join(out, "plan.json")))["counts"]["cells_done"] == s["cells"]["done"]

    again = run(str(p), "--collect", "--merge", str(halves[1]), "--json")   # its own records are kept
    assert json.loads(again.stdout)["merged"] == {"from": 1, "copied": 0, "already_present": len(names[1::2])}
    bad = run(str(p), "--merge", str(halves[1]))
    assert bad.returncode == 2 and "--merge: only with --collect" in bad.stderr
    nofolder = run(str(p), "--collect", "--merge", str(tmp_path / "nothing"))
    assert nofolder.returncode == 2 and "not a run folder" in nofolder.stderr


def test_a_training_record_names_what_it_produced(tmp_path):
    """ACT's smoke training in a real sweep: its record has each checkpoint's SHA-256 (that of the
    file's bytes) and the last row of the training's CSV log, every column; the selection, the
    validation evaluations and the test (and their shards) name the digests of the checkpoints they
    ran, and an evaluation handed a checkpoint with other bytes than its training recorded refuses
    it."""
    import csv
    import re

    from harness.sweep.stages import file_sha256, run_eval
    out = str(tmp_path / "run")
    options = {"steps": 4, "checkpoint_every": 2, "log_every": 1, "image_size": 32, "batch_size": 2,
               "chunk_size": 5, "num_threads": 1}
    doc = {"name": "train_record", "output": out, "profile": "smoke",
           "grid": {"tasks": ["open_drawer"], "demos": [1], "seeds": [0], "variations": [{"cameras": ["front"]}],
                    "methods": [{"name": "act", "options": options}]},
           "evaluation": {"val_episodes": 2, "test_episodes": 2, "image_size": 32, "max_steps": 3, "shard_episodes": 1}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p))
    assert r.returncode == 0, r.stderr[-3000:]
    recs = records(out)
    (train,) = [x for x in recs.values() if x["stage"] == "train"]
    assert [c["step"] for c in train["checkpoints"]] == [2, 4]
    for c in train["checkpoints"]:
        assert re.fullmatch(r"[0-9a-f]{64}", c["sha256"]) and c["sha256"] == file_sha256(os.path.join(out, c["path"]))
    assert train["checkpoints"][0]["sha256"] != train["checkpoints"][1]["sha256"]
    with open(os.path.join(out, train["train_log"]), newline="") as f:
        last = list(csv.DictReader(f))[-1]
    assert train["train_log"].endswith("train_log.csv") and set(train["last_losses"]) == set(last) >= {"step", "loss"}
    assert {k: float(v) for k, v in last.items()} == {k: float(v) for k, v in train["last_losses"].items()}
    assert train["last_losses"]["step"] == 4
    # the machine the worker trained on: what picks torch's kernels, and the threads it used
    m = train["machine"]
    assert m["torch_threads"] == 1 and m["cpus"] == os.cpu_count() and isinstance(m["cpu_flags"], list)
    assert m["torch_cpu_capability"] in ("DEFAULT", "AVX2", "AVX512", "ZVECTOR", "VSX") and "deterministic_algorithms" in m
    # the trained network's size, as the runner built it at this configuration
    from methods.runner import get_runner
    options = {k: v for k, v in train["config"].items() if k != "profile"}
    net = get_runner("act")(options, profile=train["config"].get("profile", "smoke")).build_model(1)
    assert train["training"]["parameters"] == sum(p.numel() for p in net.parameters()) > 0
    digest = {c["step"]: c["sha256"] for c in train["checkpoints"]}
    (sel,) = [x for x in recs.values() if x["stage"] == "select"]
    assert sel["chosen"]["policy"]["sha256"] == digest[sel["chosen"]["policy"]["step"]]
    assert [c["sha256"] for c in sel["checkpoints"]["policy"]] == [digest[2], digest[4]]
    evals = [x for x in recs.values() if x["stage"] in ("eval", "test", "shard")]     # each of 2 shards
    assert len(evals) == 3 * 3 and all(x["checkpoints"]["policy"]["sha256"] == digest[x["checkpoints"]["policy"]["step"]]
                                   for x in evals)
    (test,) = [x for x in evals if x["stage"] == "test"]
    assert test["checkpoints"]["policy"]["sha256"] == sel["chosen"]["policy"]["sha256"]
    c = train["checkpoints"][-1]
    with pytest.raises(RuntimeError, match="not the file its training recorded"):
        run_eval("act", "smoke", train["config"], {"policy": os.path.join(out, c["path"])}, "open_drawer",
                 {"sim": "pybullet", "test_sim": "pybullet", "fas": False, "nsv": False, "appearance": None,
                  "cameras": ["front"]}, "test", 1, None, 32, checkpoint_sha256={"policy": digest[2]})


def test_a_checkpoint_has_the_same_bytes_in_every_process(tmp_path):
    """safetensors writes its header's metadata in a per-process order; save_checkpoint writes it
    sorted, so the same weights and header are the same file (and SHA-256) wherever they are saved,
    and the file loads as before."""
    code = ("import sys, torch; from methods.checkpoint import save_checkpoint; "
            "save_checkpoint(sys.argv[1], {'w': torch.arange(6.0).reshape(2, 3), 'b': torch.ones(2, dtype=torch.float64)}, "
            "method='m', policy='acting', step=3, config={'lr': 0.1, 'seed': 0, 'size': 8}, training={'alpha': [1.0]})")
    paths = [str(tmp_path / f"c{i}.safetensors") for i in range(3)]
    for p in paths:
        subprocess.run([sys.executable, "-c", code, p], cwd=ROOT, env=env(), check=True, timeout=SUBPROCESS_WAIT_S)
    blobs = [open(p, "rb").read() for p in paths]
    assert blobs[0] == blobs[1] == blobs[2]
    from methods.checkpoint import load_checkpoint
    state, meta = load_checkpoint(paths[0], method="m", policy="acting")
    assert state["w"].tolist() == [[0, 1, 2], [3, 4, 5]] and state["b"].dtype.is_floating_point
    assert meta["step"] == 3 and meta["config"] == {"lr": 0.1, "seed": 0, "size": 8} and meta["training"] == {"alpha": [1.0]}


@pytest.mark.integration
def test_a_resource_no_node_has_is_refused_before_anything_runs(tmp_path):
    """resources.train.gpus=1 on a cluster without a GPU (this machine's local Ray): exit 2 with
    one line naming the stage kind, what it asks and what the cluster's nodes have, and nothing
    recorded (Ray alone would queue the training forever). A kind the plan has no stage left of
    is not checked: a run whose trainings are all done may ask for a GPU it no longer needs."""
    out = str(tmp_path / "run")
    doc = spec(out)
    doc["resources"] = {"train": {"gpus": 1}}
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p))
    assert r.returncode == 2, r.stderr[-3000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: resources.train: the train stages ask 1 CPUs, 1 GPUs; no node of the cluster "
                           "has that (1 node: 2 CPUs, 0 GPUs"), last
    assert not os.path.isdir(os.path.join(out, "records")) or not os.listdir(os.path.join(out, "records"))
    assert not os.path.exists(os.path.join(out, "spec.yaml")) and not os.path.exists(os.path.join(out, "plan.json"))
    # only methods that train nothing: no train stage is left, so the GPU ask does not matter
    doc["grid"]["methods"] = [{"name": "expert"}]
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p))
    assert r.returncode == 0, r.stderr[-3000:]


def test_a_stage_records_the_cost_it_was_estimated_at_and_the_report_sums_both(reference, tmp_path):
    """A stage run in a folder whose earlier records measured its rate keeps the sweep's estimate
    of it (``estimate_s``, worker-seconds) and its kind's CPUs beside its ``wall_s``; neither is
    part of what a rerun compares; reports/compute.py sums what the planned stages spent and the
    estimates they kept."""
    import shutil

    from reports.compute import compute
    out = tmp_path / "run"
    shutil.copytree(reference["dir"], out)
    doc = spec(str(out))
    doc["grid"]["seeds"] = [0, 1, 2]                   # seed 2's stages: new, at the rates seeds 0-1 measured
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    r = run(str(p), "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    old, new = records(reference["dir"]), records(str(out))
    ran = {sid: rec for sid, rec in new.items() if sid not in old}
    assert ran and all(rec["cpus"] == 1.0 for rec in ran.values())
    tests = [rec for sid, rec in ran.items() if sid.startswith(("test-", "shard-test-"))]
    assert tests and all(rec["estimate_s"] > 0 for rec in tests)
    # the reference ran in an empty folder: no earlier record had measured a smoke-profile rate
    assert not any("estimate_s" in rec for rec in old.values())
    for sid, rec in ran.items():
        assert record_equal_view(rec) == record_equal_view({k: v for k, v in rec.items() if k not in ("estimate_s", "cpus")})

    got = compute(out)
    planned = {s["id"]: s["kind"] for c in json.load(open(out / "plan.json"))["cells"] for s in c["stages"]
               if s["kind"] in ("demos", "train", "select", "test") and s["id"] in new}
    assert got.stages == len(planned)
    assert got.stages - got.without_estimate == sum("estimate_s" in new[sid] for sid in planned)
    test_h = sum(new[sid]["wall_s"] for sid, kind in planned.items() if kind == "test") / 3600
    assert abs(got.spent_h["test"] - test_h) < 1e-9
    assert got.cells_measured == got.cells_planned == len(json.load(open(out / "plan.json"))["cells"])
    assert sorted(got.seeds.values()) == [1, 1, 3, 3]    # expert and noop train nothing: one cell each
    assert "that recorded an estimate before they ran" in got.sentence()
