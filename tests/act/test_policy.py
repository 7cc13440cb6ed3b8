"""ACTPolicy: shapes, loss, normalisation, persistence, action selection, inputs, analysis."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn
from torch.utils.data import default_collate

import tactile_zoo as tz
from tactile_zoo.act import ACTConfig, ACTPolicy
from tactile_zoo.act.layers import MultiHeadAttention
from tactile_zoo.analysis import attention_mass
from tactile_zoo.data import EpisodeDataset
from tactile_zoo.training.act import act_param_groups

from .test_ensemble import offline_ensemble
from .tiny import ACTION_DIM, CHUNK, STATE_DIM, tiny_batch, tiny_config, tiny_policy

pytestmark = pytest.mark.usefixtures("torch_single_thread")


def _stats() -> dict[str, dict[str, torch.Tensor]]:
    return {
        "observation.state": {"mean": torch.randn(STATE_DIM), "std": torch.rand(STATE_DIM) + 0.5},
        "action": {"mean": torch.randn(ACTION_DIM), "std": torch.rand(ACTION_DIM) + 0.5},
    }


@cache
def _shared_policy() -> ACTPolicy:
    torch.manual_seed(0)
    return tiny_policy(cameras=("wrist", "side")).eval()


# --------------------------------------------------------------------------- shapes


@settings(max_examples=8)
@given(batch=st.integers(1, 3), grid=st.tuples(st.integers(1, 3), st.integers(1, 2)))
def test_output_shapes(batch: int, grid: tuple[int, int]) -> None:
    policy = _shared_policy()
    policy.config.input_shapes = None  # each example brings its own camera image size
    policy.reset()
    b = tiny_batch(policy, batch, hw=(32 * grid[0], 32 * grid[1]), tactile_hw=(32, 32))
    chunk = policy.predict_action_chunk(b)
    assert chunk.shape == (batch, CHUNK, ACTION_DIM) and torch.isfinite(chunk).all()
    assert policy.select_action_from_batch(b).shape == (batch, ACTION_DIM)
    policy.train()
    try:
        loss, logs = policy(b)
    finally:
        policy.eval()
    assert loss.shape == () and set(logs) == {"l1", "kl"} and torch.isfinite(loss)
    n_obs = 2 * grid[0] * grid[1] + 2  # two cameras + two 32x32 tactile sensors (1 token each)
    groups = policy.obs_encoder.token_groups
    assert sum(sl.stop - sl.start for sl in groups.values()) == n_obs


# --------------------------------------------------------------------------- parameter count


def test_vision_only_parameter_count_matches_lerobot_defaults() -> None:
    """LeRobot's ACT defaults (chunk 100), one 3x480x640 camera, 14-D state and action.

    LeRobot's count, term by term: ResNet-18 convolutions (FrozenBatchNorm2d holds buffers, not
    parameters; no fc) 11,166,912; CVAE encoder and encoder 4 layers of 4,333,184 each; decoder
    5,384,832 + final LayerNorm 1,024; projections, CLS, 1-D and query embeddings and head.
    """
    with torch.device("meta"):
        obs = tz.build(None, cameras=("top",), vision_pretrained=False)
        policy = ACTPolicy(ACTConfig(chunk_size=100), obs, action_dim=14, state_dim=14)
    d, f, a, s, z, k = 512, 3200, 14, 14, 32, 100
    attn = 4 * d * d + 4 * d
    enc_layer = attn + (d * f + f + f * d + d) + 4 * d
    dec_layer = 2 * attn + (d * f + f + f * d + d) + 6 * d
    resnet18_convs = 11_689_512 - 513_000 - 9_600  # torchvision total - fc - BatchNorm affine
    lerobot = (
        resnet18_convs
        + (d * 512 + d)  # 1x1 conv to dim_model
        + 4 * enc_layer  # CVAE encoder
        + d  # CVAE CLS embedding
        + 2 * (s * d + d)  # CVAE state + action projections
        + (d * 2 * z + 2 * z)  # CLS -> (mu, logvar)
        + 4 * enc_layer
        + dec_layer
        + 2 * d  # decoder final LayerNorm
        + (s * d + d)  # state projection
        + (z * d + d)  # latent projection
        + 2 * d  # learned 1-D positions of [latent, state]
        + k * d  # decoder query positions
        + (d * a + a)  # action head
    )
    ours = sum(p.numel() for p in policy.parameters())
    assert lerobot == 51_613_582
    assert ours == lerobot
    camera = sum(p.numel() for p in policy.obs_encoder.camera_encoder.parameters())
    assert camera == resnet18_convs


# --------------------------------------------------------------------------- attention


def test_attention_matches_torch_multihead_attention() -> None:
    ours = MultiHeadAttention(16, 4, dropout=0.0)
    with torch.no_grad():
        ours.in_proj_bias.normal_()
        ours.out_proj.bias.normal_()
    ref = nn.MultiheadAttention(16, 4, batch_first=True)
    ref.load_state_dict(ours.state_dict())
    x, mem, pos = torch.randn(2, 5, 16), torch.randn(2, 7, 16), torch.randn(1, 7, 16)
    pad = torch.zeros(2, 7, dtype=torch.bool)
    pad[1, 4:] = True
    # Positions go on keys only; values are the raw memory (and q is k for self-attention).
    expected, expected_w = ref(x, mem + pos, mem, key_padding_mask=pad)
    torch.testing.assert_close(ours(x, mem + pos, mem, pad), expected, atol=1e-5, rtol=1e-5)
    qk = x + pos[:, :5]
    torch.testing.assert_close(ours(qk, qk, x), ref(qk, qk, x)[0], atol=1e-5, rtol=1e-5)
    out, weights = ours.forward_with_weights(x, mem + pos, mem)
    ref_out, ref_w = ref(x, mem + pos, mem)
    torch.testing.assert_close(out, ref_out, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(weights.mean(1), ref_w, atol=1e-6, rtol=1e-5)
    assert expected_w[1, :, 4:].abs().max() == 0


def test_transformer_matrices_are_xavier_initialised() -> None:
    policy = tiny_policy(tactile=False, dim_feedforward=256, n_encoder_layers=2)
    w = policy.encoder.layers[1].linear1.weight  # (256, 32): xavier bound sqrt(6 / 288)
    bound = (6 / sum(w.shape)) ** 0.5
    assert w.abs().max() <= bound and w.abs().max() > 0.9 * bound
    assert torch.count_nonzero(policy.encoder.layers[0].self_attn.in_proj_bias) == 0


# --------------------------------------------------------------------------- loss


def test_l1_counts_valid_entries_only_and_kl_matches_its_formula() -> None:
    policy = tiny_policy(dropout=0.0)
    policy.set_normalization(_stats())
    b = tiny_batch(policy, 3)
    captured = {}
    policy.vae_latent_proj.register_forward_hook(lambda m, i, o: captured.update(out=o))
    torch.manual_seed(5)
    policy.train()
    loss, logs = policy(b)
    mu, logvar = captured["out"].chunk(2, dim=-1)
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(-1).mean()
    torch.testing.assert_close(logs["kl"], kl.detach())
    torch.testing.assert_close(loss, logs["l1"] + 10.0 * logs["kl"])

    # Eval mode: z = 0, kl = 0; recompute L1 by hand from the predicted chunk.
    policy.eval()
    loss_eval, logs_eval = policy(b)
    assert logs_eval["kl"] == 0 and torch.equal(loss_eval, logs_eval["l1"])
    pred = policy.predict_action_chunk(b)
    std, mean = policy.action_std, policy.action_mean
    err = ((pred - mean) / std - (b["action"] - mean) / std).abs()
    valid = ~b["action_is_pad"]
    expected = err[valid].sum() / (valid.sum() * ACTION_DIM)
    torch.testing.assert_close(logs_eval["l1"], expected, atol=1e-5, rtol=1e-5)
    # Padded targets do not matter.
    b2 = dict(b)
    b2["action"] = b["action"].clone()
    b2["action"][b["action_is_pad"]] = 1e3
    assert torch.equal(policy(b2)[0], loss_eval)


def test_tiny_policy_overfits_a_tiny_batch() -> None:
    """Loss falls 10x (and L1 4x) within a few hundred AdamW steps on four fixed samples.

    The camera ResNet-18 is frozen here only to keep the test cheap on two shared cores
    (its Adam update over 11 M parameters dominated the step); everything else trains.
    """
    torch.manual_seed(0)
    policy = tiny_policy(tactile=False, dropout=0.0).train()
    policy.obs_encoder.camera_encoder.requires_grad_(False)
    policy.set_normalization(_stats())
    b = tiny_batch(policy, 4, hw=(16, 16), generator=torch.Generator().manual_seed(1))
    opt = torch.optim.AdamW(act_param_groups(policy, lr=1e-3, backbone_lr=1e-3, weight_decay=0.0))
    first = None
    for _ in range(300):
        loss, logs = policy(b)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        first = first if first is not None else (loss.item(), logs["l1"].item())
        if loss.item() < first[0] / 10 and logs["l1"].item() < first[1] / 4:
            break
    assert loss.item() < first[0] / 10, (first, loss.item())
    assert logs["l1"].item() < first[1] / 4, (first, logs["l1"].item())


# --------------------------------------------------------------------------- training details


def test_frozen_tactile_encoder_gets_no_gradients_and_stays_in_eval_mode() -> None:
    policy = tiny_policy(frozen_tactile=True).train()
    tactile = policy.obs_encoder.tactile_encoder
    assert not tactile.training and policy.obs_encoder.camera_encoder.training
    loss, _ = policy(tiny_batch(policy, 2))
    loss.backward()
    assert all(p.grad is None and not p.requires_grad for p in tactile.parameters())
    assert policy.obs_encoder.camera_encoder.backbone.conv1.weight.grad is not None
    assert policy.obs_encoder.fusion.proj.weight.grad is not None
    groups = act_param_groups(policy, lr=1e-4, backbone_lr=1e-5, weight_decay=1e-4)
    grouped = {id(p) for g in groups for p in g["params"]}
    assert not grouped & {id(p) for p in tactile.parameters()}
    policy.eval().train()
    assert not tactile.training


def test_param_groups_split_backbones_from_the_rest() -> None:
    policy = tiny_policy(frozen_tactile=False)
    groups = {
        g["name"]: g for g in act_param_groups(policy, lr=1e-4, backbone_lr=1e-5, weight_decay=0.1)
    }
    assert groups["policy"]["lr"] == 1e-4 and groups["backbone"]["lr"] == 1e-5
    backbone = {id(p) for p in groups["backbone"]["params"]}
    obs = policy.obs_encoder
    expected = {id(p) for m in (obs.camera_encoder, obs.tactile_encoder) for p in m.parameters()}
    assert backbone == expected
    rest = {id(p) for p in groups["policy"]["params"]}
    assert id(obs.camera_proj.weight) in rest and id(policy.query_pos) in rest
    assert len(backbone) + len(rest) == len(list(policy.parameters()))
    defaults = act_param_groups(policy)
    assert [g["lr"] for g in defaults] == [1e-5, 1e-5] and defaults[0]["weight_decay"] == 1e-4
    torch.optim.AdamW(act_param_groups(policy))  # accepted as is


def test_training_works_after_inference_calls() -> None:
    policy = tiny_policy().eval()
    b = tiny_batch(policy, 2)
    policy.select_action_from_batch(
        b
    )  # caches built under inference_mode must not leak into autograd
    policy.train()
    loss, _ = policy(b)
    loss.backward()
    assert policy.pos_1d.grad is not None and policy.query_pos.grad is not None


# --------------------------------------------------------------------------- persistence


def test_save_load_gives_identical_actions(tmp_path: Path) -> None:
    policy = tiny_policy(cameras=("wrist", "side")).eval()
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(torch.randn_like(p) * 0.01)
    policy.set_normalization(_stats())
    b = tiny_batch(policy, 2)
    expected = policy.predict_action_chunk(b)
    policy.save_pretrained(tmp_path / "policy")
    cfg = json.loads((tmp_path / "policy" / "config.json").read_text())
    assert cfg["kind"] == "act_policy"
    kwargs = cfg["kwargs"]
    assert (kwargs["action_dim"], kwargs["state_dim"]) == (ACTION_DIM, STATE_DIM)
    assert kwargs["config"]["chunk_size"] == CHUNK
    assert kwargs["config"]["input_shapes"]["observation.images.side"] == [3, 32, 32]
    assert kwargs["obs_encoder"]["kind"] == "observation_encoder"
    assert kwargs["obs_encoder"]["kwargs"]["cameras"] == ["wrist", "side"]
    for loaded in (
        tz.from_pretrained(tmp_path / "policy"),
        ACTPolicy.from_pretrained(tmp_path / "policy"),
    ):
        assert isinstance(loaded, ACTPolicy)
        loaded.eval()
        assert torch.equal(loaded.predict_action_chunk(b), expected)
        assert torch.equal(loaded.action_std, policy.action_std)
        assert bool(loaded.normalization_set)
        assert loaded.config == policy.config
        with pytest.raises(ValueError, match=r"expected shape \(B, 3, 32, 32\)"):
            loaded.predict_action_chunk(tiny_batch(loaded, 1, hw=(64, 64)))


def test_normalisation_floors_std_and_validates() -> None:
    policy = tiny_policy(tactile=False, std_floor=0.05)
    stats = _stats()
    stats["action"]["std"] = torch.tensor([0.0, 1.0, 2.0])
    policy.set_normalization(stats)
    assert torch.equal(policy.action_std, torch.tensor([0.05, 1.0, 2.0]))
    with pytest.raises(ValueError, match=r"expected shape \(4,\), got \(3,\)"):
        policy.set_normalization({**stats, "observation.state": stats["action"]})
    with pytest.raises(KeyError, match="'action' is missing"):
        policy.set_normalization({"observation.state": stats["observation.state"]})
    bad = _stats()
    bad["action"]["mean"][0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        policy.set_normalization(bad)


# --------------------------------------------------------------------------- action selection


def test_select_action_ensembling_equals_offline_average_over_a_rollout() -> None:
    policy = tiny_policy(temporal_ensemble_coeff=0.1).eval()
    policy.set_normalization(_stats())
    g = torch.Generator().manual_seed(3)
    observations = [tiny_batch(policy, 2, generator=g) for _ in range(CHUNK + 5)]
    chunks = torch.stack([policy.predict_action_chunk(o) for o in observations])
    policy.reset()
    actions = torch.stack([policy.select_action_from_batch(o) for o in observations])
    torch.testing.assert_close(actions.double(), offline_ensemble(chunks, 0.1), atol=1e-5, rtol=0)
    # A reset starts a new episode: the first action is the first chunk's first action.
    policy.reset()
    assert torch.equal(policy.select_action_from_batch(observations[4]), chunks[4][:, 0])
    assert not policy.training  # select_action never switches modes


def test_action_queue_executes_n_action_steps_per_chunk() -> None:
    policy = tiny_policy(temporal_ensemble_coeff=None, n_action_steps=3).eval()
    g = torch.Generator().manual_seed(4)
    observations = [tiny_batch(policy, 1, generator=g) for _ in range(7)]
    calls = []
    original = policy.predict_action_chunk
    policy.predict_action_chunk = lambda b: calls.append(b) or original(b)  # type: ignore[method-assign]
    actions = [policy.select_action_from_batch(o) for o in observations]

    def index(obs: dict) -> int:
        return next(i for i, o in enumerate(observations) if o is obs)

    assert [index(c) for c in calls] == [0, 3, 6]
    chunk0 = original(observations[0])
    for i in range(3):
        assert torch.equal(actions[i], chunk0[:, i])
    assert torch.equal(actions[3], original(observations[3])[:, 0])
    policy.reset()
    policy.select_action_from_batch(observations[1])
    assert index(calls[-1]) == 1


def test_set_execution_switches_a_loaded_policy_to_chunked_execution() -> None:
    # sim eval --n-action-steps K / --no-ensemble act on a saved (ensembling) policy.
    policy = tiny_policy(temporal_ensemble_coeff=0.1).eval()
    g = torch.Generator().manual_seed(5)
    observations = [tiny_batch(policy, 1, generator=g) for _ in range(5)]
    policy.set_execution(n_action_steps=2)
    assert policy.ensembler is None and policy.config.temporal_ensemble_coeff is None
    actions = [policy.select_action_from_batch(o) for o in observations]
    assert torch.equal(actions[1], policy.predict_action_chunk(observations[0])[:, 1])
    assert torch.equal(actions[2], policy.predict_action_chunk(observations[2])[:, 0])
    policy.set_execution(ensemble=True)
    assert policy.config.n_action_steps == 1 and policy.ensembler is not None
    assert policy.ensembler.coeff == pytest.approx(0.01), "the default: it had none"
    with pytest.raises(ValueError, match="n_action_steps must be 1"):
        policy.set_execution(n_action_steps=3, ensemble=0.1)
    policy.set_execution(ensemble=0.1)
    assert policy.config.temporal_ensemble_coeff == pytest.approx(0.1)
    assert policy.config.n_action_steps == 1 and policy.ensembler.coeff == pytest.approx(0.1)
    policy.set_execution(ensemble=-0.5)  # the newest predictions weigh most
    weights = policy.ensembler.weights
    assert bool((weights[1:] > weights[:-1]).all())
    with pytest.raises(ValueError, match="finite number"):
        policy.set_execution(ensemble=float("nan"))
    with pytest.raises(ValueError, match="n_action_steps"):
        policy.set_execution(n_action_steps=CHUNK + 1)
    with pytest.raises(ValueError, match="n_action_steps must be 1"):
        policy.set_execution(n_action_steps=2, ensemble=True)


# --------------------------------------------------------------------------- action modes


def _delta_policy() -> ACTPolicy:
    obs = tz.build(None, cameras=("wrist", "side"), dim=32, vision_pretrained=False)
    return ACTPolicy(tiny_config(action_mode="delta"), obs, action_dim=8, state_dim=8).eval()


def test_delta_actions_convert_back_to_the_recorded_absolute_targets(synthetic_dir: Path) -> None:
    """A policy that predicts the dataset's normalised delta chunk exactly returns the recorded
    absolute targets (padded steps: the last target, as in the absolute dataset)."""
    delta = EpisodeDataset(synthetic_dir, chunk_size=CHUNK, action_mode="delta")
    absolute = EpisodeDataset(synthetic_dir, chunk_size=CHUNK)
    policy = _delta_policy()
    assert policy.delta_dims == 7
    policy.set_normalization(delta.stats())
    assert not torch.equal(policy.action_mean, absolute.stats()["action"]["mean"])

    def exact(batch, state, *args, **kwargs):  # the normalised targets of the batch itself
        return (batch["action"] - policy.action_mean) / policy.action_std, None, None, []

    policy._run = exact  # type: ignore[method-assign]
    indices = [0, 7, 29, 30, 55, 59]  # both episodes, windows running past their ends
    batch = default_collate([delta[i] for i in indices])
    expected = default_collate([absolute[i] for i in indices])["action"]
    torch.testing.assert_close(policy.predict_action_chunk(batch), expected, rtol=0, atol=1e-5)
    policy.reset()
    torch.testing.assert_close(
        policy.select_action_from_batch(batch), expected[:, 0], rtol=0, atol=1e-5
    )


def test_action_mode_is_saved_with_the_policy(tmp_path: Path) -> None:
    policy = _delta_policy()
    policy.set_normalization(
        {
            k: {"mean": torch.randn(8), "std": torch.rand(8) + 0.5}
            for k in ("observation.state", "action")
        }
    )
    b = {
        "observation.images.wrist": torch.rand(2, 3, 32, 32),
        "observation.images.side": torch.rand(2, 3, 32, 32),
        "observation.state": torch.randn(2, 8),
    }
    expected = policy.predict_action_chunk(b)
    policy.save_pretrained(tmp_path / "policy")
    saved = json.loads((tmp_path / "policy" / "config.json").read_text())
    assert saved["kwargs"]["config"]["action_mode"] == "delta"
    loaded = ACTPolicy.from_pretrained(tmp_path / "policy").eval()
    assert loaded.config.action_mode == "delta" and loaded.delta_dims == 7
    assert torch.equal(loaded.predict_action_chunk(b), expected)
    with pytest.raises(ValueError, match=r"action_mode must be one of \('absolute', 'delta'\)"):
        ACTConfig(action_mode="relative")
    with pytest.raises(ValueError, match=r"delta_dims must be an int in .*\[1, 3\].*got 5"):
        tiny_policy(action_mode="delta", delta_dims=5)  # action_dim 3, state_dim 4


# --------------------------------------------------------------------------- bad inputs


def test_bad_inputs_raise_clear_errors() -> None:
    policy = tiny_policy().eval()
    good = tiny_batch(policy, 2)
    policy.predict_action_chunk(good)  # records the input sizes

    missing = {k: v for k, v in good.items() if k != "observation.tactile.right"}
    with pytest.raises(KeyError, match=r"missing \['observation.tactile.right'\]"):
        policy.select_action_from_batch(missing)
    with pytest.raises(KeyError, match="'action_is_pad'"):
        policy({k: v for k, v in good.items() if k != "action_is_pad"})

    resized = dict(good, **{"observation.images.wrist": torch.rand(2, 3, 64, 32)})
    with pytest.raises(
        ValueError, match=r"observation.images.wrist: expected shape \(B, 3, 32, 32\)"
    ):
        policy.select_action_from_batch(resized)

    with pytest.raises(
        ValueError, match=r"observation.state: expected shape \(B, 4\), got \(2, 5\)"
    ):
        policy.select_action_from_batch(dict(good, **{"observation.state": torch.randn(2, 5)}))
    with pytest.raises(ValueError, match=r"observation.state: expected batch size 2"):
        policy.select_action_from_batch(dict(good, **{"observation.state": torch.randn(3, 4)}))

    nan_state = good["observation.state"].clone()
    nan_state[0, 1] = float("nan")
    with pytest.raises(ValueError, match=r"observation.state: expected finite values, got 1 NaN"):
        policy.select_action_from_batch(dict(good, **{"observation.state": nan_state}))
    nan_image = good["observation.tactile.left"].clone()
    nan_image[1, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="observation.tactile.left: expected finite values"):
        policy.select_action_from_batch(dict(good, **{"observation.tactile.left": nan_image}))

    with pytest.raises(TypeError, match="floating-point"):
        policy.select_action_from_batch(
            dict(good, **{"observation.images.wrist": torch.zeros(2, 3, 32, 32, dtype=torch.uint8)})
        )
    with pytest.raises(ValueError, match=r"action: expected shape \(2, 8, 3\)"):
        policy(dict(good, action=torch.randn(2, 8, 2)))
    with pytest.raises(ValueError, match=r"action_is_pad: expected shape \(2, 8\)"):
        policy(dict(good, action_is_pad=torch.zeros(2, 7, dtype=torch.bool)))
    with pytest.raises(TypeError, match="mapping"):
        policy.select_action_from_batch([good])  # type: ignore[arg-type]


def test_constructor_checks() -> None:
    obs = tz.build(None, cameras=("wrist",), dim=16, vision_pretrained=False)
    with pytest.raises(ValueError, match="dim=16 tokens but config.dim_model=32"):
        ACTPolicy(tiny_config(), obs, action_dim=3, state_dim=4)
    with pytest.raises(ValueError, match="action_dim must be a positive int"):
        ACTPolicy(tiny_config(dim_model=16), obs, action_dim=0, state_dim=4)
    with pytest.raises(TypeError, match="ObservationEncoder"):
        ACTPolicy(tiny_config(), nn.Linear(2, 2), action_dim=3, state_dim=4)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- analysis


def test_attention_mass_covers_every_input_group() -> None:
    policy = tiny_policy(cameras=("wrist", "side")).train()
    b = tiny_batch(policy, 2, hw=(64, 64))
    mass = attention_mass(policy, b)
    assert set(mass) == {
        "latent",
        "state",
        "camera.wrist",
        "camera.side",
        "tactile.left",
        "tactile.right",
    }
    assert abs(sum(mass.values()) - 1.0) < 1e-5
    assert all(0.0 <= v <= 1.0 for v in mass.values())
    assert policy.training  # the mode is restored

    # Cross-check against the explicit attention of the decoder's cross-attention layer.
    policy.eval()
    captured = {}
    layer = policy.decoder.layers[0].cross_attn
    hook = layer.register_forward_hook(lambda m, i, o: captured.update(q=i[0], k=i[1]))
    with torch.no_grad():
        policy(b)
    hook.remove()
    q, k, _ = layer._project(captured["q"], captured["k"], captured["k"])
    probs = (q @ k.transpose(-2, -1) / q.shape[-1] ** 0.5).softmax(-1).mean(dim=(0, 1, 2))
    groups = policy.obs_encoder.token_groups
    torch.testing.assert_close(mass["latent"], probs[0].item(), atol=1e-5, rtol=1e-4)
    wrist = groups["camera.wrist"]
    expected = probs[wrist.start + 2 : wrist.stop + 2].sum().item()
    torch.testing.assert_close(mass["camera.wrist"], expected, atol=1e-5, rtol=1e-4)


# --------------------------------------------------------------------------- inference copies


def _randomise_batchnorm(policy: ACTPolicy) -> None:
    with torch.no_grad():
        for m in policy.modules():
            if type(m).__name__ == "FrozenBatchNorm2d":
                m.running_mean.normal_(0, 0.2)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0, 0.2)


def test_fused_copy_gives_the_same_actions_and_refuses_training(tmp_path: Path) -> None:
    policy = tiny_policy(cameras=("wrist", "side")).eval()
    _randomise_batchnorm(policy)
    policy.set_normalization(_stats())
    b = tiny_batch(policy, 2, hw=(64, 64), tactile_hw=(64, 64))
    expected = policy.predict_action_chunk(b)
    fused = policy.fused_for_inference()
    n_bn = sum(type(m).__name__ == "FrozenBatchNorm2d" for m in fused.modules())
    assert n_bn == 0  # 20 per ResNet-18 (stem, 16 in blocks, 3 downsample), two ResNets
    assert fused.obs_encoder.camera_encoder.backbone.conv1.bias is not None
    torch.testing.assert_close(fused.predict_action_chunk(b), expected, atol=1e-4, rtol=1e-4)
    actions = [fused.select_action_from_batch(b) for _ in range(3)]
    policy.reset()
    torch.testing.assert_close(actions, [policy.select_action_from_batch(b) for _ in range(3)])
    # The original is untouched and still trains and saves.
    assert sum(type(m).__name__ == "FrozenBatchNorm2d" for m in policy.modules()) == 40
    with pytest.raises(RuntimeError, match="inference copy"):
        fused(b)
    with pytest.raises(RuntimeError, match="inference copy"):
        fused.save_pretrained(tmp_path / "fused")

    low = policy.fused_for_inference(dtype=torch.bfloat16)
    assert low.encoder.layers[0].linear1.weight.dtype == torch.bfloat16
    assert low.decoder.layers[0].linear1.weight.dtype == torch.float32
    deviation = ((low.predict_action_chunk(b) - expected) / policy.action_std).abs().max()
    assert 0 < deviation < 0.1
    with pytest.raises(ValueError, match="dtype must be"):
        policy.fused_for_inference(dtype=torch.int8)


def test_select_action_takes_raw_observations_only_and_names_the_batch_method() -> None:
    policy = tiny_policy().eval()
    with pytest.raises(TypeError, match="select_action_from_batch"):
        policy.select_action(tiny_batch(policy, 1))


def test_the_network_is_a_plain_module_and_the_policy_keeps_its_flat_keys() -> None:
    from tactile_zoo.act.model import ACT

    policy = tiny_policy()
    network = ACT(policy.config, policy.obs_encoder, ACTION_DIM, STATE_DIM)
    assert not isinstance(network, tz.hub.PretrainedMixin)
    # The saved layout is the network's: same keys, no "model." prefix, nothing added.
    assert set(policy.state_dict()) == set(network.state_dict())
    loss, parts = network(tiny_batch(policy, 2))
    assert loss.dim() == 0 and set(parts) == {"l1", "kl"}


def test_an_unsaved_policy_describes_itself_as_an_act_policy() -> None:
    # One record of how it was built: the same config before and after save_pretrained.
    config = tz.registry.get_build_config(tiny_policy())
    assert config["kind"] == "act_policy" and set(config["kwargs"]) == {
        "config",
        "action_dim",
        "state_dim",
        "obs_encoder",
        "preprocessor",
    }
