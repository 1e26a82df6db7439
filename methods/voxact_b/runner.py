"""VoxAct-B as a Runner: training the acting and stabilizing policies, checkpoints, and the
keyframe rollout (detect -> roles and language goal -> crop -> alternate policy predictions)."""
from __future__ import annotations

import csv
import os
import sys
import time
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn as nn

from methods.checkpoint import Checkpoint, load_checkpoint, save_checkpoint, trainable_parameters
from methods.perception.detection import LEARNED_NAMES, is_simulator_stand_in
from methods.runner import BenchRow, Runner, register
from methods.voxact_b.config import VoxActBConfig
from methods.voxact_b.data import (ARM_INDEX, KeyframeDataset, crop_bounds, proprio_size, proprio_vector,
                                   rotation_from_bins)
from methods.voxact_b.lamb import Lamb
from methods.voxact_b.language import make_language_encoder
from methods.voxact_b.model import VoxelPerceiver, losses, voxel_ijk
from methods.voxact_b.perceiver_io import CLIP_CONTEXT, CLIP_TOKEN_DIM, PerActPerceiver

ARCH_FIELDS = ("voxel_size", "stem_channels", "patch", "token_dim", "latents", "latent_dim", "layers", "heads",
               "dropout", "text_encoder", "rotation_resolution", "final_conv", "step_embedding", "network",
               "proprio", "arm_id_loss")
# what a checkpoint from before an architecture field existed was built with
ARCH_BEFORE = {"final_conv": False, "step_embedding": False, "network": "compact", "proprio": "both_arms"}


class VoxelPolicy(nn.Module):
    """One policy: the language encoder and the voxel network (``network``: the official
    ``PerActPerceiver``, whose goal tokens are CLIP's 77 x 512 or the learned stand-in's of that
    shape, or the compact ``VoxelPerceiver``)."""

    def __init__(self, cfg: VoxActBConfig):
        super().__init__()
        if cfg.network == "peract":
            self.language = make_language_encoder(cfg.text_encoder, CLIP_TOKEN_DIM, CLIP_CONTEXT)
            self.net = PerActPerceiver(cfg.voxel_size, cfg.stem_channels, cfg.patch, cfg.latents, cfg.latent_dim,
                                       cfg.layers, cfg.heads, self.language.dim, self.language.length,
                                       proprio_size(cfg), cfg.dropout, 360 // cfg.rotation_resolution,
                                       arm_prediction=cfg.arm_id_loss)
            return
        self.language = make_language_encoder(cfg.text_encoder, cfg.token_dim)
        self.net = VoxelPerceiver(cfg.voxel_size, cfg.stem_channels, cfg.patch, cfg.token_dim, cfg.latents,
                                  cfg.latent_dim, cfg.layers, cfg.heads, self.language.dim, self.language.length,
                                  cfg.dropout, 360 // cfg.rotation_resolution, cfg.final_conv,
                                  cfg.step_embedding, proprio_size(cfg))

    def forward(self, voxels, proprio, goals, arm_id, step=None):
        return self.net(voxels, proprio, self.language(goals), arm_id, step)

    def trainable_state(self) -> dict[str, torch.Tensor]:
        return {k: v for k, v in self.state_dict().items() if not k.startswith("language.model.")}


def decode_keyframe(out: dict[str, torch.Tensor], j: int, bounds, cfg: VoxActBConfig):
    """Sample ``j`` of a policy's output as a ``PoseAction``: the next-best voxel's centre, the
    rotation of the best bins, the gripper-open and collide flags."""
    from methods.perception import voxel_index_to_point
    from tasks.types import PoseAction
    V = cfg.voxel_size
    pos = voxel_index_to_point(voxel_ijk(int(out["trans"][j].argmax()), V), bounds, V)
    quat = rotation_from_bins(out["rot"][j].argmax(-1).cpu().numpy(), cfg.rotation_resolution)
    return PoseAction(position=np.asarray(pos, float), quaternion=np.asarray(quat, float),
                      gripper_open=bool(out["open"][j].argmax() == 1), collide=bool(out["collide"][j].argmax() == 1))


def _optimizer(cfg: VoxActBConfig, params):
    if cfg.optimizer == "lamb":
        return Lamb(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)


@register
class VoxActBRunner(Runner):
    """VoxAct-B (the paper's method). Ablations are presets of the same runner's flags."""
    name = "voxact_b"
    label = "VoxAct-B (ours)"
    version = 2          # the official rollout budget (25 actions in all); 32 goal tokens
    config_cls = VoxActBConfig
    policies: ClassVar[tuple[str, ...]] = ("acting", "stabilizing")
    PRESET: ClassVar[dict] = {}
    resumable_training = True

    def __init__(self, config=None, profile: str = "smoke"):
        if not isinstance(config, VoxActBConfig):
            config = self.config_cls.from_profile(profile, **{**self.PRESET, **(config or {})})
        super().__init__(config)
        self.policies = ("acting", "stabilizing") if self.config.policy_mode == "acting_stabilizing" else ("left", "right")
        self.models: dict[str, VoxelPolicy] = {}

    def tags(self) -> dict:
        """The detector its reset reads (``test_detector`` where set; every variant detects the object
        to pick roles and the goal; ``crop`` says whether the grid is cropped around it), the network, and the stand-ins
        (``reports/standins.py``' codes): a simulator detector, and the learned word embedding
        where no local CLIP model encodes the goal."""
        c = self.config
        det, dconf = (c.test_detector, c.test_detector_config) if c.test_detector else (c.detector, c.detector_config)
        stand_ins = {}
        if is_simulator_stand_in(det):
            stand_ins["detector"] = det
        if c.text_encoder == "learned":
            stand_ins["text_encoder"] = "learned_embedding"
        out = {"detector": det, "crop": bool(c.crop), "voxel_size": c.voxel_size, "network": c.network,
               "stand_ins": stand_ins}
        if c.test_detector:
            out["training_detector"] = c.detector     # what training's auto-alpha read
        if det in LEARNED_NAMES:
            from methods.perception.learned import training_tags
            out["detector_training"] = training_tags(dconf)
        return out

    @staticmethod
    def search_space(trial) -> dict[str, Any]:
        """Overrides for one Optuna trial (``harness tune``): the training choices the cpu profile
        departs from the paper on (config.py), between PerAct's values and the cpu profile's."""
        return {"lr": trial.suggest_float("lr", 1e-4, 3e-3, log=True),
                "trans_label_sigma": trial.suggest_categorical("trans_label_sigma", [0.0, 1.0, 2.0]),
                "aug_translation": trial.suggest_categorical("aug_translation", [0.0, 0.03, 0.125]),
                "aug_yaw_deg": trial.suggest_categorical("aug_yaw_deg", [0.0, 10.0, 45.0]),
                "dropout": trial.suggest_categorical("dropout", [0.0, 0.1]),
                "merge_repeated_keyframes": trial.suggest_categorical("merge_repeated_keyframes", [False, True]),
                "step_embedding": trial.suggest_categorical("step_embedding", [False, True])}

    # ------------------------------------------------------------------ diagnostics and benchmarks
    def keyframe_errors(self, policy: str, demos: list[str], progress: bool = True) -> dict:
        from methods.voxact_b.diagnose import keyframe_errors
        return keyframe_errors(self, policy, demos, progress=progress).summary()

    @classmethod
    def keyframe_ceiling(cls, dataset: str, profile: str = "paper", exact: bool = False, alpha: float | None = None,
                         merge_repeated_keyframes: bool = False) -> dict:
        """The keyframe-replay oracle (``methods/voxact_b/oracle.py``) at this variant's action
        space in ``profile``: its voxel size, crop (the alpha crop, or the full 2 m scene) and
        rotation bins."""
        from methods.voxact_b.oracle import replay_keyframes
        c = cls(profile=profile).config
        V, rot = (None, None) if exact else (c.voxel_size, c.rotation_resolution)
        per = replay_keyframes(dataset, voxel_size=V, crop=bool(c.crop), alpha=alpha if alpha is not None else c.alpha,
                               rotation_resolution=rot, merge_repeated_keyframes=merge_repeated_keyframes)
        where = ("exact keyframes" if exact else
                 f"{V}^3 voxels over {'the alpha crop' if c.crop else 'the full 2 m scene'}, {rot}-degree rotation bins")
        return {"snapped_to": where, "voxel_size": V, "crop": bool(c.crop), "rotation_resolution": rot,
                "per_episode": per}

    @classmethod
    def bench_rows(cls) -> list[BenchRow]:
        if cls.rates_of:            # an ablation preset: VoxAct-B's network, benched as VoxAct-B
            return []
        return [BenchRow("VoxAct-B cpu (50^3)", kwargs={"profile": "cpu"}, gpu=True),
                BenchRow("VoxAct-B paper (50^3, 2048x512)", kwargs={"profile": "paper", "iterations": 2},
                         paper_size=True, gpu=True, reference="Bimanual PerActs paper (100^3) [reference]"),
                BenchRow("VoxAct-B", kind="video", kwargs={"image_size": 96})]

    @classmethod
    def bench_train(cls, profile: str = "cpu", iterations: int | None = None, device: str = "cpu", **kw) -> dict:
        from methods.voxact_b.bench import bench_train
        return bench_train(cls.name, profile, iterations, device=device, **kw)

    # ------------------------------------------------------------------ training
    def train(self, datasets, out_dir, policy=None, progress=True, resume: bool = False) -> dict[str, list[Checkpoint]]:
        """Trains each policy (or only ``policy``); ``resume``: go on from the policy's resume file
        in ``out_dir`` where a stopped training left one (``methods/resume.py``)."""
        from tqdm import tqdm

        from methods import resume as resuming
        cfg = self.config
        if cfg.num_threads > 0:
            torch.set_num_threads(cfg.num_threads)
        os.makedirs(out_dir, exist_ok=True)
        todo = self.policies if policy is None else (policy,)
        result: dict[str, list[Checkpoint]] = {}
        for k, pol in enumerate(todo):
            if pol not in self.policies:
                raise ValueError(f"policy: {self.name} has no policy {pol!r}; it has {', '.join(self.policies)}")
            seed = cfg.seed * 1000 + self.policies.index(pol)
            torch.manual_seed(seed)
            rng = np.random.default_rng(seed)
            data = KeyframeDataset(datasets, pol, cfg)
            model = VoxelPolicy(cfg).to(cfg.device)
            opt = _optimizer(cfg, [p for p in model.parameters() if p.requires_grad])
            log_path = self.train_log_path(out_dir, pol)
            ckpts: list[Checkpoint] = []
            start, resumed_at = 0, []
            got = resuming.load(out_dir, pol, cfg.to_dict(), type(cfg).ADDED_FIELDS) if resume else None
            if got is not None:                 # a stopped training of this policy: go on after its step
                start, ckpts, resumed_at = resuming.restore(got, {"model": model, "optimizer": opt}, {"batches": rng},
                                                             partial_models=True)
            from torch.utils.tensorboard import SummaryWriter
            appending = start > 0 and resuming.trim_csv_log(log_path, start)
            with open(log_path, "a" if appending else "w", newline="") as logf, \
                    SummaryWriter(os.path.join(out_dir, "tensorboard", pol), purge_step=start + 1 if start else None) as tb:
                log = csv.writer(logf)
                if not appending:
                    log.writerow(["step", "total", "trans", "rot", "open", "collide", "arm_id", "trans_err_voxels", "wall_s"])
                    logf.flush()
                t0 = time.perf_counter()
                bar = tqdm(range(start + 1, cfg.steps + 1), desc=f"train {self.name}/{pol}", disable=not progress,
                           file=sys.stderr, unit="it", initial=start, total=cfg.steps)
                model.train()
                schedule = resuming.Schedule(cfg.steps)
                for step in bar:
                    idx = rng.integers(0, len(data), cfg.batch_size)
                    b = data.batch(idx, rng, cfg.device)
                    out = model(b["voxels"], b["proprio"], b["goals"], b["arm_id"], b["step"])
                    ls = losses(out, b["target"], cfg.arm_id_loss, cfg.trans_label_sigma)
                    opt.zero_grad(set_to_none=True)
                    ls["total"].backward()
                    opt.step()
                    with torch.no_grad():
                        V = cfg.voxel_size
                        pi, ti = voxel_ijk(out["trans"].argmax(1), V), voxel_ijk(b["target"]["trans"], V)
                        err = (pi - ti).float().norm(dim=1).mean().item()
                    if step % 10 == 0 or step == cfg.steps:
                        log.writerow([step, *(f"{ls[x].item():.5f}" for x in ("total", "trans", "rot", "open", "collide", "arm_id")),
                                      f"{err:.3f}", f"{time.perf_counter() - t0:.1f}"])
                        logf.flush()
                        for x in ("total", "trans", "rot", "open", "collide", "arm_id"):
                            tb.add_scalar(f"loss/{x}", ls[x].item(), step)
                        tb.add_scalar("trans_err_voxels", err, step)
                        tb.add_scalar("lr", opt.param_groups[0]["lr"], step)
                        bar.set_postfix(loss=f"{ls['total'].item():.3f}", trans_err=f"{err:.2f}")
                    checkpointed = step % cfg.checkpoint_every == 0 or step == cfg.steps
                    if checkpointed:
                        path = self.checkpoint_path(out_dir, pol, step)
                        facts = {"alphas": [round(a, 4) for a in data.alphas], "samples": len(data),
                                 "parameters": trainable_parameters(model)}
                        if resumed_at:
                            facts["resumed_at"] = resumed_at
                        ckpts.append(save_checkpoint(path, model.trainable_state(), method=self.name, policy=pol,
                                                     step=step, config=cfg.to_dict(), training=facts))
                    if resume and schedule.due(step, checkpointed):
                        resuming.save(out_dir, pol, step, config=cfg.to_dict(), generators={"batches": rng},
                                      states={"model": model.trainable_state(), "optimizer": opt.state_dict()},
                                      checkpoints=ckpts, resumed_at=resumed_at)
            resuming.finish(out_dir, pol)
            result[pol] = ckpts
        return result

    # ------------------------------------------------------------------ loading
    def load(self, checkpoints: dict[str, str] | None) -> None:
        if not checkpoints:
            raise ValueError(f"{self.name} needs checkpoints for {', '.join(self.policies)}")
        if self.config.num_threads > 0:
            torch.set_num_threads(self.config.num_threads)
        missing = [p for p in self.policies if p not in checkpoints]
        if missing:
            raise ValueError(f"checkpoint: no checkpoint given for policy {missing[0]!r} of {self.name}")
        for pol in self.policies:
            self.load_policy(pol, checkpoints[pol])

    def load_policy(self, pol: str, path: str) -> None:
        """Loads one policy's checkpoint (its architecture fields override the config's)."""
        state, meta = load_checkpoint(path, method=self.name, policy=pol)
        arch = {k: meta["config"][k] for k in ARCH_FIELDS if k in meta["config"]}
        arch = {**ARCH_BEFORE, **arch}               # checkpoints from before these options
        cfg = self.config.replace(**arch)
        model = VoxelPolicy(cfg).to(cfg.device)
        res = model.load_state_dict(state, strict=False)
        unexpected = list(res.unexpected_keys)
        missing_keys = [k for k in res.missing_keys if not k.startswith("language.model.")]
        if unexpected or missing_keys:
            from methods.checkpoint import CheckpointError
            raise CheckpointError(f"checkpoint {path!r} does not fit {self.name}'s model")
        model.eval()
        self.models[pol] = model
        self.config = cfg

    # ------------------------------------------------------------------ acting
    def reset(self, env, obs, info, acting: str | None = None) -> None:
        """Detects the object, chooses the roles from it (``acting``: keeps those) and crops there."""
        from methods.perception import make_detector
        from methods.perception.roles import found_roles
        from methods.perception.detection import TASK_QUERY
        from methods.perception.detection import front_points
        from methods.perception.voxel import SCENE_CENTRE, SCENE_SIZE_X
        cfg = self.config
        self.task = env.task_name
        name, dconf = (cfg.test_detector, cfg.test_detector_config) if cfg.test_detector else (cfg.detector, cfg.detector_config)
        det = make_detector(name, stand_in=env.stand_in, **dconf).detect(obs, TASK_QUERY[self.task])
        self.detection = det
        found = found_roles(self.task, det)
        if found is None:       # nothing to crop on, or no pose to choose the roles from
            self.policy_failure = "not_detected"
        self.acting = acting or found or "right"
        self.goal = env.goal_for(self.acting)
        obj_pts = None
        if cfg.auto_alpha and cfg.crop and not self.policy_failure:   # the detected object's own points
            pts, valid = front_points(obs.cameras["front"])
            obj_pts = pts[det.mask & valid]
        centre = np.asarray(SCENE_CENTRE, float) if self.policy_failure else det.centroid
        self.bounds = crop_bounds(cfg, self.task, centre, obj_pts)
        self.alpha = float(self.bounds.size[0] / SCENE_SIZE_X)
        stab = "right" if self.acting == "left" else "left"
        self.arm_of = {"acting": self.acting, "stabilizing": stab, "left": "left", "right": "right"}
        # the official rollouts: VoxAct-B's alternates stabilizing, acting (its w/o acting-and-
        # stabilizing ablation too); Bimanual PerActs' alternates left, right whatever the roles
        order = ["left", "right"] if cfg.arm_order == "left_first" else [stab, self.acting]
        self.schedule = [order] if cfg.execution == "concurrent" else [[a] for a in order]
        self.turn = 0
        self.count = {"left": 0, "right": 0}

    def replaced(self, env, obs) -> None:
        """The object moved after the roles were chosen (official Open Jar evaluation): detect and
        crop again where it is now, keeping the roles (and so the language goal) chosen before."""
        self.reset(env, obs, {}, acting=self.acting)

    def _policy_for(self, arm: str) -> str:
        return next(p for p in self.policies if self.arm_of[p] == arm)

    @torch.no_grad()
    def predict(self, obs, arm: str):
        """The keyframe action for one physical arm from the current observation."""
        cfg = self.config
        vox = self.voxel_grid(obs, self.bounds)[None].to(cfg.device)
        prop = proprio_vector({a: obs.arms[a].gripper_open for a in ("left", "right")},
                              {a: obs.arms[a].finger_positions for a in ("left", "right")},
                              self.count[arm], cfg.episode_length, arm if cfg.proprio == "own_arm" else None)
        model = self.models[self._policy_for(arm)]
        out = model(vox, torch.from_numpy(prop)[None].to(cfg.device), [self.goal],
                    torch.tensor([ARM_INDEX[arm]], device=cfg.device), torch.tensor([self.count[arm]], device=cfg.device))
        return decode_keyframe(out, 0, self.bounds, cfg)

    def voxel_bounds(self):
        """The crop the next keyframe is predicted over (None before the first reset)."""
        return getattr(self, "bounds", None)

    def voxel_grid(self, obs, bounds):
        """The (10, V, V, V) grid of the configured cameras' fused point cloud over ``bounds``."""
        from methods.perception import fuse_cameras, voxelize
        cfg = self.config
        cloud = fuse_cameras({c: obs.cameras[c] for c in cfg.cameras if c in obs.cameras})
        return voxelize(cloud.points, cloud.colours, bounds, cfg.voxel_size)

    def act(self, obs):
        if self.policy_failure:
            return None
        arms = self.schedule[self.turn % len(self.schedule)]
        if all(self.count[a] >= self.config.episode_length for a in arms):
            return None
        action = {}
        for a in arms:
            action[a] = self.predict(obs, a)
            self.count[a] += 1
        self.turn += 1
        return action


def _preset(name: str, label: str, doc: str, **preset):
    cls = type(f"VoxActB_{name}", (VoxActBRunner,), {"name": name, "label": label, "PRESET": preset, "__doc__": doc,
                                                      "__module__": __name__,
                                                      "rates_of": VoxActBRunner.name})   # the same network
    cls.policies = ("left", "right") if preset.get("policy_mode") == "left_right" else ("acting", "stabilizing")
    return register(cls)


WoVLM = _preset("voxact_b_wo_vlm", "VoxAct-B w/o VLMs", "w/o VLMs: no detection crop; the full 2 m scene with the same V.", crop=False)
WoSAM = _preset("voxact_b_wo_sam", "VoxAct-B w/o Segment Anything", "w/o Segment Anything: the centroid from the detector's box (sim_box stand-in).",
                detector="sim_box")
WoAS = _preset("voxact_b_wo_acting_stabilizing", "VoxAct-B w/o acting and stabilizing", "w/o acting and stabilizing: a left policy and a right policy.",
               policy_mode="left_right")
WoArmID = _preset("voxact_b_wo_arm_id", "VoxAct-B w/o arm ID", "w/o arm ID: the arm-ID loss is switched off.", arm_id_loss=False)
