"""The paper profiles run the official networks: VoxAct-B's and Bimanual PerActs' PerceiverIO layer
for layer (parameter counts against the official code's), Bimanual PerActs as VoxAct-B ran it, ACT's
backbone learning rate; every runner names its stand-ins in its tags; real weights load from a
local path (tiny random models saved with ``save_pretrained``)."""
from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from methods.runner import get_runner
from methods.voxact_b.runner import VoxelPolicy
from tasks.demos import DemoSpec, record_demos

SIZE = 96


# ------------------------------------------------------------------ the official parameter count
def official_parameters(voxel_size: int, low_dim_size: int, arm_pred_loss: bool) -> dict[str, int]:
    """Parameters of VoxAct-B's ``PerceiverVoxelLangEncoder`` (peract/agents/peract_bc/
    perceiver_lang_io.py) per layer, from the shapes its constructor builds with VoxAct-B's
    settings: im_channels 64, voxel_patch_size = stride 5, num_latents 2048, latent_dim 512,
    transformer_depth 6, latent_heads 8 x latent_dim_head 64, cross_heads 1 x cross_dim_head 64,
    final_dim 64, lang_fusion_type seq (CLIP token embeddings 77 x 512), pos_encoding_with_lang,
    72 rotation classes, 2 grip and 2 collision classes. Written from the shapes, not from the code.

    At 50^3 voxels, 7 proprioception inputs and the arm head (VoxAct-B's policies):
    pos_encoding (77 + 10^3) x 128 = 137,856; input_preprocess 10 x 64 + 64 = 704; patchify
    64 x 64 x 5^3 + 64 = 512,064; lang_preprocess 512 x 128 + 128 = 65,664; proprio_preprocess
    7 x 64 + 64 = 512; latents 2048 x 512 = 1,048,576; encoder cross-attention (LayerNorms 512 and
    128, to_q 512 x 64, to_kv 128 x 128, to_out 64 x 512 + 512) 83,712 and its GEGLU feed-forward
    (LayerNorm, 512 x 4096 + 4096, 2048 x 512 + 512) 3,151,360; 6 self-attention layers of
    1,050,112 + 3,151,360 = 25,208,832; decoder cross-attention (LayerNorms 128 and 512, to_q
    128 x 64, to_kv 512 x 128, to_out 64 x 128 + 128) 83,328; up0 (128 x 64 x 5^3 + 64) +
    (64 x 64 x 5^3 + 64) = 1,536,128; final 128 x 64 x 27 + 64 = 221,248; trans_decoder 64 x 27 + 1
    = 1,729; dense0 1024 x 256 + 256 = 262,400; dense1 256 x 64 + 64 = 16,448;
    rot_grip_collision_ff 64 x 220 + 220 = 14,300; dense2 1024 x 64 + 64 = 65,600; arm_ff 64 x 2 + 2
    = 130. Total 32,410,591 (32,344,861 without the arm head)."""
    C, D, g, E, N, T, L = 64, 128, voxel_size // 5, 512, 2048, 77, 512
    conv = lambda cin, cout, k: cin * cout * k ** 3 + cout          # noqa: E731
    lin = lambda fin, fout, bias=True: fin * fout + (fout if bias else 0)   # noqa: E731
    attn = lambda q, kv, inner: lin(q, inner, False) + lin(kv, 2 * inner, False) + lin(inner, q)   # noqa: E731
    ff = lambda d: 2 * d + lin(d, 2 * 4 * d) + lin(4 * d, d)       # noqa: E731  (with its LayerNorm)
    flat = 4 * C + 4 * D + 4 * C
    parts = {
        "pos_encoding": (T + g ** 3) * D, "input_preprocess": conv(10, C, 1), "patchify": conv(C, C, 5),
        "lang_preprocess": lin(L, D), "proprio_preprocess": lin(low_dim_size, C), "latents": N * E,
        "cross_attend_blocks": 2 * E + 2 * D + attn(E, D, 64) + ff(E),
        "layers": 6 * (2 * E + attn(E, E, 8 * 64) + ff(E)),
        "decoder_cross_attn": 2 * D + 2 * E + attn(D, E, 64),
        "up0": conv(D, 64, 5) + conv(64, 64, 5), "final": conv(2 * C, C, 3), "trans_decoder": conv(64, 1, 3),
        "dense0": lin(flat, 256), "dense1": lin(256, 64), "rot_grip_collision_ff": lin(64, 3 * 72 + 2 + 2),
    }
    if arm_pred_loss:
        parts.update(dense2=lin(flat, 64), arm_ff=lin(64, 2))
    return parts


# our module names for the official layers
OURS = {"cross_attend_blocks": ("cross_attn", "cross_ff")}


def _ours_by_official_layer(net, parts: dict) -> dict[str, int]:
    sizes = {}
    for name in parts:
        mods = OURS.get(name, (name,))
        sizes[name] = sum(p.numel() for m in mods
                          for p in ([getattr(net, m)] if isinstance(getattr(net, m), torch.nn.Parameter)
                                    else getattr(net, m).parameters()))
    return sizes


def test_the_official_figure_is_what_its_layers_add_up_to():
    assert sum(official_parameters(50, 7, True).values()) == 32_410_591
    assert sum(official_parameters(50, 7, False).values()) == 32_344_861
    assert sum(official_parameters(100, 4, False).values()) == 33_240_669


@pytest.mark.parametrize("method,voxels,low_dim,arm_head", [
    ("voxact_b", 50, 7, True),                      # VoxAct-B: dominant / assistive, arm_pred_loss True
    ("voxact_b_wo_arm_id", 50, 7, False),          # w/o arm ID: no arm-prediction head
    ("bimanual_peracts", 100, 4, False),           # PerAct per arm: its own arm's 4 inputs, no arm head
])
def test_paper_network_has_the_official_parameters_layer_for_layer(method, voxels, low_dim, arm_head):
    cfg = get_runner(method)(profile="paper").config
    assert cfg.network == "peract"
    net = VoxelPolicy(cfg).net
    parts = official_parameters(voxels, low_dim, arm_head)
    assert _ours_by_official_layer(net, parts) == parts
    assert sum(p.numel() for p in net.parameters()) == sum(parts.values())
    # the shapes that set the count: 128-wide tokens (64 voxel + 64 proprioception channels) over
    # CLIP's 77 tokens and the voxel patches, CLIP's 512-wide token features in, leaky ReLUs
    assert net.pos_encoding.shape == (1, 77 + (voxels // 5) ** 3, 128)
    assert net.lang_preprocess.in_features == 512 and net.proprio_preprocess[0].in_features == low_dim
    assert any(isinstance(m, torch.nn.LeakyReLU) for m in net.modules())
    assert not any(isinstance(m, torch.nn.GELU) for m in net.modules())
    assert hasattr(net, "arm_ff") == arm_head


def test_cpu_and_smoke_profiles_keep_the_compact_network():
    from methods.voxact_b.model import VoxelPerceiver
    for method in ("voxact_b", "bimanual_peracts"):
        for profile in ("cpu", "smoke"):
            cfg = get_runner(method)(profile=profile).config
            assert cfg.network == "compact" and isinstance(VoxelPolicy(cfg).net, VoxelPerceiver)


def test_official_network_options_are_checked():
    from methods.config import ConfigError
    R = get_runner("voxact_b")
    for bad, field in (({"token_dim": 64}, "token_dim"), ({"step_embedding": True}, "step_embedding"),
                       ({"final_conv": False}, "final_conv"), ({"network": "perceiver"}, "network")):
        with pytest.raises(ConfigError, match=f"^{field}:"):
            R(bad, profile="paper")


# ------------------------------------------------------------------ the official network at smoke size
SMALL_PERACT = {"network": "peract", "stem_channels": 4, "token_dim": 8, "latents": 8, "latent_dim": 16, "heads": 2,
                "final_conv": True, "step_embedding": False}


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    d = tmp_path_factory.mktemp("demos")
    return record_demos(DemoSpec(task="open_drawer", num=2, image_size=SIZE, cameras=("front",)), str(d), progress=False)


@pytest.mark.integration
def test_official_network_learns_a_batch(demos):
    """The official architecture at smoke width fits two demos' acting keyframes (real voxel grids)."""
    from methods.voxact_b.config import VoxActBConfig
    from methods.voxact_b.data import KeyframeDataset
    from methods.voxact_b.model import losses
    torch.manual_seed(0)
    cfg = VoxActBConfig.from_profile("smoke", image_size=SIZE, cameras=("front",), voxel_size=10, aug_translation=0.0,
                                     aug_yaw_deg=0.0, dropout=0.0, **SMALL_PERACT)
    data = KeyframeDataset([demos], "acting", cfg)
    model = VoxelPolicy(cfg)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    b = data.batch(range(0, len(data), 4), rng=None)      # 3-D convolutions are slow on a CPU: a few samples
    n = len(b["goals"])
    first = None
    for _ in range(40):
        out = model(b["voxels"], b["proprio"], b["goals"], b["arm_id"], b["step"])
        ls = losses(out, b["target"], True, cfg.trans_label_sigma)
        first = first if first is not None else ls["total"].item()
        opt.zero_grad()
        ls["total"].backward()
        opt.step()
    assert set(out) == {"trans", "rot", "open", "collide", "arm_id"}
    assert out["trans"].shape == (n, cfg.voxel_size ** 3) and out["rot"].shape == (n, 3, 72)
    assert ls["total"].item() < 0.5 * first, (first, ls["total"].item())


@pytest.mark.integration
@pytest.mark.slow
def test_official_network_trains_loads_and_acts_through_the_runner(demos, tmp_path):
    from harness.evaluation.evaluate import evaluate
    R = get_runner("voxact_b")
    cfg = {"image_size": SIZE, "cameras": ("front",), "steps": 2, "checkpoint_every": 2, "episode_length": 2,
           **SMALL_PERACT}
    ck = R(cfg, profile="smoke").train([demos], str(tmp_path / "ck"), progress=False)
    paths = {k: v[-1].path for k, v in ck.items()}
    # a runner configured with the compact network takes the checkpoints' network
    r = R({"image_size": SIZE, "cameras": ("front",), "episode_length": 2}, profile="smoke")
    r.load(paths)
    assert r.config.network == "peract" and type(r.models["acting"].net).__name__ == "PerActPerceiver"
    res = evaluate(r, "open_drawer", 1, image_size=SIZE, cameras=("front",), progress=False)
    assert res["episodes"] == 1 and res["per_episode"][0]["keyframes"] >= 1


# ------------------------------------------------------------------ Bimanual PerActs as VoxAct-B ran it
def test_bimanual_peracts_defaults_follow_the_official_baseline():
    for profile in ("smoke", "cpu", "paper"):
        c = get_runner("bimanual_peracts")(profile=profile).config
        assert c.arm_id_loss is False                                   # arm_pred_loss: False
        assert c.keyframe_buffers == {"left": 12, "right": 4}          # keypoint_discovery, which_arm left / right
        assert c.arm_order == "left_first" and c.proprio == "own_arm" and c.policy_mode == "left_right"
    v = get_runner("voxact_b")(profile="cpu").config
    assert (v.arm_id_loss, v.keyframe_buffers, v.arm_order, v.proprio) == (True, None, "stabilizing_first", "both_arms")


@pytest.mark.integration
def test_bimanual_peracts_keyframes_use_the_buffer_of_each_arm(demos):
    from methods.voxact_b.data import arm_keyframes
    from tasks.keyframes import keyframes
    peracts = get_runner("bimanual_peracts")({"merge_repeated_keyframes": False}, profile="smoke").config
    voxact = get_runner("voxact_b")({"merge_repeated_keyframes": False}, profile="smoke").config
    differs = {"left": 0, "right": 0}
    with h5py.File(demos, "r") as f:
        for name in sorted(k for k in f if k.startswith("episode_")):
            ep = f[name]
            for arm, buf in (("left", 12), ("right", 4)):
                opened, vel = ep[f"arms/{arm}/gripper_open"][()], ep[f"arms/{arm}/joint_velocities"][()]
                assert arm_keyframes(ep, arm, peracts) == keyframes(opened, vel, buf)
                stored = [int(k) for k in ep[f"keyframes/{arm}"][()]]
                assert arm_keyframes(ep, arm, voxact) == stored       # VoxAct-B: the stored, role-based ones
                differs[ep.attrs["acting_arm"]] += stored != keyframes(opened, vel, buf)
    # the stored buffers follow the roles (acting 4, stabilizing 12): a right-acting demo's are
    # PerAct's (left 12, right 4); a left-acting demo's are the other way round, and they matter
    assert differs == {"left": differs["left"], "right": 0} and differs["left"] >= 1


@pytest.mark.integration
@pytest.mark.slow
def test_bimanual_peracts_acts_left_then_right_whatever_the_roles(demos, tmp_path):
    from harness.evaluation.evaluate import evaluate
    R = get_runner("bimanual_peracts")
    cfg = {"image_size": SIZE, "cameras": ("front",), "steps": 2, "checkpoint_every": 2, "episode_length": 2}
    ck = R(cfg, profile="smoke").train([demos], str(tmp_path / "ck"), progress=False)
    r = R(cfg, profile="smoke")
    r.load({k: v[-1].path for k, v in ck.items()})
    arms: list[tuple[str, str]] = []
    predict = r.predict

    def recording(obs, arm):
        arms.append((r.acting, arm))
        return predict(obs, arm)
    r.predict = recording
    res = evaluate(r, "open_drawer", 2, image_size=SIZE, cameras=("front",), progress=False)
    assert {p["acting_arm"] for p in res["per_episode"]} == {"left", "right"}
    for acting in ("left", "right"):
        turns = [a for act, a in arms if act == acting]
        assert turns and turns[0] == "left" and turns[:2] in (["left"], ["left", "right"])
    # the policies' proprioception is their own arm's: 4 inputs
    assert r.models["left"].net.proprio[0].in_features == 4


# ------------------------------------------------------------------ ACT's backbone learning rate
def test_act_trains_its_backbone_at_its_own_rate():
    from methods.act.config import ACTConfig
    R = get_runner("act")
    paper = ACTConfig.from_profile("paper")
    assert (paper.lr, paper.lr_backbone) == (3e-5, 1e-5)
    # the groups, on a smoke-sized model with the paper's two rates
    r = R({"lr": paper.lr, "lr_backbone": paper.lr_backbone}, profile="smoke")
    model = r.build_model(1)
    opt = r.make_training(model)["optimizer"]
    assert [g["lr"] for g in opt.param_groups] == [3e-5, 1e-5]
    backbone = {id(p) for p in model.backbone.parameters()}
    assert {id(p) for p in opt.param_groups[1]["params"]} == backbone
    assert not backbone & {id(p) for p in opt.param_groups[0]["params"]}
    assert sum(len(g["params"]) for g in opt.param_groups) == len(list(model.parameters()))
    # cpu trains its randomly initialised backbone at the main rate
    cpu = R(profile="cpu")
    assert cpu.config.lr_backbone is None
    assert [g["lr"] for g in cpu.make_training(model)["optimizer"].param_groups] == [1e-4, 1e-4]


# ------------------------------------------------------------------ stand-ins in every record's tags
def _tiny_clip_text_model(path):
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer
    words = ["<|startoftext|>", "<|endoftext|>"] + [f"{c}</w>" for c in "abcdefghijklmnopqrstuvwxyz"] + \
        list("abcdefghijklmnopqrstuvwxyz")
    vocab = {w: i for i, w in enumerate(words)}
    vocab_file, merges_file = path / "vocab.json", path / "merges.txt"
    path.mkdir(parents=True, exist_ok=True)
    import json
    vocab_file.write_text(json.dumps(vocab))
    merges_file.write_text("#version: 0.2\n")
    tok = CLIPTokenizer(str(vocab_file), str(merges_file))
    torch.manual_seed(0)
    model = CLIPTextModel(CLIPTextConfig(vocab_size=len(vocab), hidden_size=32, intermediate_size=37,
                                         num_hidden_layers=1, num_attention_heads=2, max_position_embeddings=77,
                                         pad_token_id=vocab["<|endoftext|>"], bos_token_id=vocab["<|startoftext|>"],
                                         eos_token_id=vocab["<|endoftext|>"]))
    model.save_pretrained(path)
    tok.save_pretrained(path)
    return model, tok


def _tiny_resnet(path):
    from transformers import ResNetConfig, ResNetModel
    torch.manual_seed(0)
    model = ResNetModel(ResNetConfig(num_channels=3, embedding_size=8, hidden_sizes=[8, 16, 32, 64], depths=[1, 1, 1, 1],
                                     layer_type="basic", hidden_act="relu", downsample_in_first_stage=False))
    model.save_pretrained(path)
    return model


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    d = tmp_path_factory.mktemp("weights")
    clip, tok = _tiny_clip_text_model(d / "clip")
    resnet = _tiny_resnet(d / "resnet")
    return {"clip": str(d / "clip"), "resnet": str(d / "resnet"), "clip_model": clip, "tokenizer": tok,
            "resnet_model": resnet}


def test_every_runner_names_its_stand_ins_with_the_reports_codes(tiny_weights):
    from methods.runner import known_methods
    from reports.standins import STAND_INS, stand_ins
    clip, resnet = tiny_weights["clip"], tiny_weights["resnet"]
    cases = [
        ("voxact_b", {}, {"detector": "sim_mask", "text_encoder": "learned_embedding"}),
        ("voxact_b", {"text_encoder": clip}, {"detector": "sim_mask"}),
        ("voxact_b", {"text_encoder": clip, "detector": "owlvit_sam"}, {}),
        ("voxact_b", {"detector": "ground_truth"}, {"detector": "ground_truth", "text_encoder": "learned_embedding"}),
        ("voxact_b_wo_sam", {}, {"detector": "sim_box", "text_encoder": "learned_embedding"}),
        ("voxact_b_wo_vlm", {}, {"detector": "sim_mask", "text_encoder": "learned_embedding"}),
        ("bimanual_peracts", {}, {"detector": "sim_mask", "text_encoder": "learned_embedding"}),
        ("bimanual_peracts", {"text_encoder": clip}, {"detector": "sim_mask"}),
        ("act", {}, {"image_backbone": "random_init"}),
        ("act", {"backbone_path": resnet}, {}),
        ("diffusion_policy", {}, {"image_backbone": "random_init"}),
        ("diffusion_policy", {"backbone_path": resnet}, {}),
        ("diffusion_policy_transformer", {}, {"image_backbone": "random_init"}),
        ("voxposer", {}, {"detector": "sim_mask", "lmp": "scripted"}),
        ("voxposer", {"detector": "owlvit_sam"}, {"lmp": "scripted"}),
        ("expert", {}, {}),
        ("noop", {}, {}),
    ]
    for method, options, want in cases:
        for profile in ("smoke", "cpu", "paper"):
            tags = get_runner(method)(options, profile=profile).tags()
            assert tags["stand_ins"] == want, (method, options, profile, tags)
            assert all(code in STAND_INS[comp] for comp, code in tags["stand_ins"].items())
            assert stand_ins(method, tags) == want           # what the reports read from a record
    # every runner of the repository names them (an empty dict: none); runners that other tests
    # register from outside methods/ (the README's example) are theirs to tag
    for name in known_methods():
        cls = get_runner(name)
        if cls.__module__.split(".")[0] == "methods":
            assert isinstance(cls(profile="smoke").tags()["stand_ins"], dict), name


def test_tags_do_not_enter_stage_ids():
    """The stand-ins were added to the tags of runners whose results are committed: the plan's ids
    and config hashes are made of the config's identity, never the tags."""
    import dataclasses

    from harness.sweep.plan import build_plan
    from harness.sweep.load import validate_doc
    spec = validate_doc({"name": "t", "profile": "cpu",
                         "grid": {"tasks": ["open_drawer"], "demos": [10], "seeds": [0],
                                  "methods": [{"name": "voxact_b"}, {"name": "act"}, {"name": "voxposer"}]}})
    plan = build_plan(spec)
    for c in plan.cells:
        assert "stand_ins" in c.tags
        before = (c.config_hash, c.stage_ids())
        c = dataclasses.replace(c, tags={})
        assert (c.config_hash, c.stage_ids()) == before


def test_added_fields_at_their_earlier_value_leave_the_identity_unchanged():
    from methods.voxact_b.config import VoxActBConfig
    cpu = VoxActBConfig.from_profile("cpu").to_dict()
    ident = VoxActBConfig.identity(cpu)
    assert not set(VoxActBConfig.ADDED_FIELDS) & set(ident) and set(cpu) - set(ident) == set(VoxActBConfig.ADDED_FIELDS)
    paper = VoxActBConfig.identity(VoxActBConfig.from_profile("paper").to_dict())
    assert paper["network"] == "peract"
    peracts = get_runner("bimanual_peracts")(profile="cpu").config
    assert {"proprio", "arm_order", "keyframe_buffers"} <= set(VoxActBConfig.identity(peracts.to_dict()))


# ------------------------------------------------------------------ real weights from a local path
@pytest.mark.integration
def test_a_local_clip_text_model_encodes_the_goal(tiny_weights, demos):
    """The frozen CLIP text model from a local directory feeds the official network (its width and
    CLIP's 77 tokens) and the compact one (32 tokens); its weights are not trained or saved."""
    from methods.voxact_b.config import VoxActBConfig
    from methods.voxact_b.data import KeyframeDataset
    clip, tok = tiny_weights["clip_model"], tiny_weights["tokenizer"]
    goal = "open the bottom drawer"
    for network, length, extra in (("peract", 77, SMALL_PERACT), ("compact", 32, {})):
        cfg = VoxActBConfig.from_profile("smoke", image_size=SIZE, cameras=("front",), text_encoder=tiny_weights["clip"],
                                         **extra)
        assert cfg.network == network
        pol = VoxelPolicy(cfg)
        feats = pol.language([goal])
        with torch.no_grad():
            want = clip(**tok([goal], padding="max_length", max_length=length, return_tensors="pt")).last_hidden_state
        assert feats.shape == (1, length, 32) and torch.allclose(feats, want, atol=1e-6)
        for k, v in pol.language.model.state_dict().items():
            assert torch.equal(v, clip.state_dict()[k]), k
        assert not any(p.requires_grad for p in pol.language.model.parameters())
        assert not any(k.startswith("language.model.") for k in pol.trainable_state())
        b = KeyframeDataset([demos], "acting", cfg).batch([0, 1], rng=None)
        out = pol(b["voxels"], b["proprio"], b["goals"], b["arm_id"], b["step"])
        assert out["trans"].shape == (2, cfg.voxel_size ** 3)


def test_a_local_resnet_is_loaded_into_act_and_diffusion_policy(tiny_weights):
    saved = tiny_weights["resnet_model"].state_dict()
    for method, options in (("act", {"backbone_norm": "batch"}), ("diffusion_policy", {"backbone_norm": "batch"})):
        r = get_runner(method)({"backbone_path": tiny_weights["resnet"], **options}, profile="smoke")
        model = r.build_model(1)
        nets = [model.backbone.net] if method == "act" else [b.net for b in model.obs_encoder.backbones]
        for net in nets:
            state = net.state_dict()
            for k, v in saved.items():
                if not k.startswith("pooler"):
                    assert torch.equal(state[k], v), (method, k)
        assert r.tags()["stand_ins"] == {}
