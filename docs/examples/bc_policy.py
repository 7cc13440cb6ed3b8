"""A behaviour-cloning policy that is not ours, built from tactile_zoo's public parts.

``tz.build`` gives the observation encoder (cameras + DIGITs + a fusion layer -> tokens); the
head, the optimiser and the loop are this file's own. Run it as a script or call ``main()``.
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn
from torch.utils.data import DataLoader

import tactile_zoo as tz
from tactile_zoo.data import EpisodeDataset, make_synthetic_episodes
from tactile_zoo.transforms import for_encoder


class BCPolicy(nn.Module):
    """Tokens ``(B, N, D)`` -> mean over tokens -> MLP -> one action ``(B, A)``."""

    def __init__(self, obs_encoder: nn.Module, state_dim: int, action_dim: int) -> None:
        super().__init__()
        self.obs_encoder = obs_encoder
        dim = obs_encoder.dim
        self.head = nn.Sequential(
            nn.Linear(dim + state_dim, 128), nn.GELU(), nn.Linear(128, action_dim)
        )

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        tokens, _ = self.obs_encoder(batch)
        return self.head(torch.cat([tokens.mean(dim=1), batch["observation.state"]], dim=-1))


def main(workdir: Path | None = None, steps: int = 5) -> dict[str, float]:
    """Train the BC policy ``steps`` steps on synthetic episodes, save it and load it back."""
    root = Path(workdir or tempfile.mkdtemp(prefix="bc_example_"))
    torch.manual_seed(0)
    make_synthetic_episodes(
        root / "episodes", 2, length=24, camera_hw=(48, 64), tactile_hw=(80, 60),
        num_blank_frames=4, cameras=("wrist",),
    )  # fmt: skip
    obs_encoder = tz.build(
        "resnet18",
        "film",
        cameras=("wrist",),
        tactile_sensors=("left", "right"),
        dim=64,
        vision_pretrained=False,
        encoder_kwargs={"img_size": [64, 48]},
    )
    dataset = EpisodeDataset(
        root / "episodes",
        tactile_transform=functools.partial(
            for_encoder, obs_encoder.tactile_encoder, num_background_frames=4
        ),
    )
    policy = BCPolicy(obs_encoder, dataset.state_dim, dataset.action_dim)
    optimiser = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    loader = DataLoader(dataset, batch_size=4, shuffle=True)
    for _, batch in zip(range(steps), loader, strict=False):
        loss = nn.functional.mse_loss(policy(batch), batch["action"][:, 0])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))

    # The tactile_zoo parts save and load on their own; the head is this file's business.
    policy.eval()
    obs_encoder.save_pretrained(root / "bc" / "obs_encoder")
    save_file(policy.head.state_dict(), str(root / "bc" / "head.safetensors"))
    obs_encoder.tactile_encoder.save_pretrained(root / "bc" / "tactile_encoder")
    obs_encoder.fusion.save_pretrained(root / "bc" / "fusion")

    loaded = BCPolicy(tz.from_pretrained(root / "bc" / "obs_encoder"), dataset.state_dim,
                      dataset.action_dim).eval()  # fmt: skip
    loaded.head.load_state_dict(load_file(str(root / "bc" / "head.safetensors")))
    batch = next(iter(DataLoader(dataset, batch_size=2)))
    with torch.no_grad():
        difference = float((policy(batch) - loaded(batch)).abs().max())
        encoder = tz.from_pretrained(root / "bc" / "tactile_encoder").eval()
        frames = batch["observation.tactile.left"]
        encoder_difference = float(
            (encoder(frames) - obs_encoder.tactile_encoder.eval()(frames)).abs().max()
        )
    fusion = tz.from_pretrained(root / "bc" / "fusion")
    return {
        "first_loss": losses[0],
        "last_loss": losses[-1],
        "reload_max_abs_difference": difference,
        "encoder_reload_max_abs_difference": encoder_difference,
        "fusion_is_film": float(type(fusion).__name__ == type(obs_encoder.fusion).__name__),
    }


if __name__ == "__main__":
    import json
    import sys

    sys.stdout.write(json.dumps(main(), indent=2) + "\n")
