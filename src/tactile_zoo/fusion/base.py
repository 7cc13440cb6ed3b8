"""Pieces every fusion layer shares: the input checks of the Fusion contract and the final
joining of visual and tactile tokens into one sequence."""

from __future__ import annotations

import torch
from torch import nn

from ..hub import PretrainedMixin
from ..validation import check_flags, check_positive_int, check_tokens


class TokenJoiner(nn.Module):
    """Adds per-source modality embeddings and concatenates ``[visual, tactile]``.

    ``forward(visual: (B, Nv, D), tactile: (B, Nt, D)) -> (B, Nv + Nt, D)``; the tactile tokens
    are ``num_tactile_sensors`` equal blocks, one per sensor.
    """

    def __init__(self, dim: int, num_tactile_sensors: int) -> None:
        super().__init__()
        self.num_tactile_sensors = num_tactile_sensors
        # Row 0 marks visual tokens, row 1 + s the tokens of tactile sensor s.
        self.modality_embed = nn.Parameter(torch.empty(1 + num_tactile_sensors, dim))
        nn.init.trunc_normal_(self.modality_embed, std=0.02)

    def forward(self, visual: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        b, nt, d = tactile.shape
        s = self.num_tactile_sensors
        per_sensor = tactile.reshape(b, s, nt // s, d) + self.modality_embed[1:, None, :]
        return torch.cat((visual + self.modality_embed[0], per_sensor.reshape(b, nt, d)), dim=1)


class FusionBase(PretrainedMixin, nn.Module):
    """Shared checks of the :class:`~tactile_zoo.protocols.Fusion` contract."""

    uses_gripper_state = False

    def __init__(self, dim: int, tactile_dim: int, num_tactile_sensors: int) -> None:
        super().__init__()
        where = type(self).__name__
        self.dim = check_positive_int(dim, f"{where}: dim")
        self.tactile_dim = check_positive_int(tactile_dim, f"{where}: tactile_dim")
        self.num_tactile_sensors = check_positive_int(
            num_tactile_sensors, f"{where}: num_tactile_sensors"
        )

    def tactile_projection(self) -> nn.Module:
        """Per-token map ``tactile_dim -> dim`` (a 1x1 convolution); identity when they agree."""
        if self.tactile_dim == self.dim:
            return nn.Identity()
        return nn.Linear(self.tactile_dim, self.dim)

    def output_tokens(self, num_visual: int, num_tactile: int) -> int:
        return num_visual + num_tactile

    def check_inputs(
        self, visual: torch.Tensor, tactile: torch.Tensor, gripper_closed: torch.Tensor
    ) -> torch.Tensor:
        """Validate the three inputs; return ``gripper_closed`` as a ``(B,)`` bool tensor."""
        name = type(self).__name__
        check_tokens(visual, f"{name} visual", dim=self.dim, finite=False)
        b = visual.shape[0]
        check_tokens(tactile, f"{name} tactile", dim=self.tactile_dim, batch=b, finite=False)
        if tactile.shape[1] % self.num_tactile_sensors:
            raise ValueError(
                f"{name} tactile: expected the tokens of {self.num_tactile_sensors} sensors "
                f"(Nt divisible by {self.num_tactile_sensors}), got Nt = {tactile.shape[1]}"
            )
        return check_flags(gripper_closed, f"{name} gripper_closed", batch=b)
