from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

import tactile_zoo as tz
from tactile_zoo.fusion.film import FiLMFusion


def _concat_twin(fusion: torch.nn.Module, dim: int, tactile_dim: int, sensors: int):
    """A Concat fusion with the FiLM fusion's projection and modality embeddings."""
    concat = tz.create_fusion(
        "concat", dim=dim, tactile_dim=tactile_dim, num_tactile_sensors=sensors
    )
    concat.proj.load_state_dict(fusion.proj.state_dict())
    concat.joiner.load_state_dict(fusion.joiner.state_dict())
    return concat


@given(
    batch=st.integers(1, 3),
    num_visual=st.integers(1, 6),
    per_sensor=st.integers(1, 4),
    sensors=st.integers(1, 3),
    dims=st.sampled_from([(8, 8), (8, 12), (16, 4)]),
)
def test_identity_on_tactile_tokens_at_init(
    batch: int, num_visual: int, per_sensor: int, sensors: int, dims: tuple[int, int]
) -> None:
    dim, tactile_dim = dims
    fusion = tz.create_fusion("film", dim=dim, tactile_dim=tactile_dim, num_tactile_sensors=sensors)
    visual = torch.randn(batch, num_visual, dim)
    tactile = torch.randn(batch, sensors * per_sensor, tactile_dim)
    closed = torch.rand(batch) > 0.5
    out = fusion(visual, tactile, closed)
    expected = _concat_twin(fusion, dim, tactile_dim, sensors)(visual, tactile, closed)
    assert torch.equal(out, expected)
    # The tactile part is exactly the projected tokens plus each sensor's modality embedding.
    emb = fusion.joiner.modality_embed
    projected = fusion.proj(tactile).reshape(batch, sensors, per_sensor, dim)
    assert torch.equal(out[:, num_visual:], (projected + emb[1:, None, :]).reshape(batch, -1, dim))


def test_one_step_moves_the_mlp_and_uses_the_gripper_state() -> None:
    torch.manual_seed(0)
    fusion = tz.create_fusion("film", dim=8, tactile_dim=6, num_tactile_sensors=2)
    last = fusion.film[2]
    before = {k: v.clone() for k, v in fusion.film.state_dict().items()}
    visual, tactile = torch.randn(4, 3, 8), torch.randn(4, 4, 6)
    closed = torch.tensor([True, False, True, False])
    # The target scales the tactile tokens only when the gripper is closed: only FiLM can fit it.
    target = fusion(visual, tactile, closed).detach().clone()
    target[closed, 3:] *= 2.0
    opt = torch.optim.Adam(fusion.parameters(), lr=1e-2)
    loss = torch.nn.functional.mse_loss(fusion(visual, tactile, closed), target)
    loss.backward()
    assert last.weight.grad is not None and last.weight.grad.abs().sum() > 0
    opt.step()
    assert not torch.equal(last.weight, before["2.weight"])
    assert not torch.equal(last.bias, before["2.bias"])
    gamma_c, beta_c = fusion.modulation(torch.tensor([True]))
    gamma_o, beta_o = fusion.modulation(torch.tensor([False]))
    assert not torch.equal(gamma_c, gamma_o) or not torch.equal(beta_c, beta_o)
    # The first layer receives gradient once the last one is non-zero.
    opt.zero_grad()
    torch.nn.functional.mse_loss(fusion(visual, tactile, closed), target).backward()
    opt.step()
    assert not torch.equal(fusion.film[0].weight, before["0.weight"])


def test_modulation_formula() -> None:
    fusion = tz.create_fusion("film", dim=4, tactile_dim=4, num_tactile_sensors=1, hidden_dim=5)
    with torch.no_grad():
        fusion.film[2].weight.normal_()
        fusion.film[2].bias.normal_()
    tactile = torch.randn(2, 3, 4)
    closed = torch.tensor([True, False])
    for i in range(2):
        h = torch.nn.functional.gelu(fusion.film[0](closed[i : i + 1].float()[:, None]))
        gamma, beta = fusion.film[2](h).chunk(2, dim=-1)
        expected = tactile[i] * (1 + gamma) + beta
        torch.testing.assert_close(fusion.modulate(tactile, closed)[i], expected)


def test_uses_gripper_state_through_build() -> None:
    model = tz.build(
        "resnet18",
        "film",
        cameras=("wrist",),
        dim=16,
        encoder_kwargs={"img_size": (32, 32)},
        vision_pretrained=False,
    )
    assert model.uses_gripper_state
    assert "observation.gripper_closed" in model.input_keys
    obs = {
        "observation.images.wrist": torch.rand(2, 3, 32, 32),
        "observation.tactile.left": torch.rand(2, 3, 32, 32),
        "observation.tactile.right": torch.rand(2, 3, 32, 32),
    }
    with pytest.raises(KeyError, match="observation.gripper_closed"):
        model(obs)


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    fusion = tz.create_fusion("film", dim=8, tactile_dim=4, num_tactile_sensors=2, hidden_dim=7)
    with torch.no_grad():
        fusion.film[2].weight.normal_()
    fusion.save_pretrained(tmp_path / "film")
    loaded = tz.from_pretrained(tmp_path / "film")
    assert isinstance(loaded, FiLMFusion) and loaded.config.hidden_dim == 7
    args = (torch.randn(2, 3, 8), torch.randn(2, 4, 4), torch.tensor([True, False]))
    assert torch.equal(loaded(*args), fusion(*args))


@pytest.mark.parametrize(
    "closed, message",
    [(torch.zeros(3), r"shape \(2,\)"), (torch.zeros(2, 2), r"shape \(2,\)")],
)
def test_bad_gripper_state(closed: torch.Tensor, message: str) -> None:
    fusion = tz.create_fusion("film", dim=8, tactile_dim=4)
    with pytest.raises(ValueError, match=message):
        fusion(torch.randn(2, 3, 8), torch.randn(2, 4, 4), closed)


def test_bad_hidden_dim() -> None:
    with pytest.raises(ValueError, match="hidden_dim"):
        tz.create_fusion("film", dim=8, tactile_dim=4, hidden_dim=0)
