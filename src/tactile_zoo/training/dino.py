"""Task ``sparsh``: Sparsh adaptation, continuing DINO self-distillation from released weights.

Student and teacher are the Sparsh ViT (:class:`~tactile_zoo.encoders.sparsh.SparshEncoder`)
with a DINO head each; the teacher is an EMA (``m = 0.998``, Sparsh's setting) of the student.
The register token plays DINO's CLS role: its final-norm output goes through the head.

Multi-crop follows Sparsh's DINO module: a crop is a rectangular *block of patch tokens* of the
6-channel stacked input ``[t, t - stride]`` (the tokens keep their own fixed sinusoidal
positions, so a block is exactly a crop at native resolution). Per shard one block size is drawn
for the 2 global crops (area fraction 0.48-1) and one for the 8 local crops (0.1-0.48), each
placed at a random position per image. The student sees every crop, the teacher the global ones.

Loss: teacher outputs are centred (``c``, an EMA with momentum 0.9 of the batch mean of teacher
outputs, all-reduced over ranks) and sharpened (softmax at ``teacher_temp``, warmed up linearly
from 0.04 to 0.07), student outputs are softened at 0.1; cross-entropy ``-sum_k t_k log s_k``
averaged over images and over every (student crop, teacher crop) pair. Sparsh sums over the pairs
and includes the pairs of a global crop with itself; we include them too but average (only the
scale of the loss changes, which AdamW is insensitive to).

The DINO heads are not released with Sparsh, so a fresh head is created and the teacher head
starts as a copy of the student head (as in DINO; Sparsh initialises them independently).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import cast

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from ..encoders.sparsh import PATCH_SIZE, SparshEncoder, sparsh_sincos_table
from ..protocols import ColorOrder
from ..registry import create_encoder
from ..transforms import TactilePipeline, for_encoder
from ..validation import check_images
from .encoder_task import EncoderPretrainTask, PretrainObjective, ema_update
from .registry import register_task


@dataclass
class DINOObjectiveConfig:
    """Hyper-parameters of the DINO continuation (defaults: Sparsh's DINO configuration).

    Attributes:
        out_dim: Prototype count of the head's last layer (Sparsh: 65536).
        hidden_dim: Head MLP hidden width.
        bottleneck_dim: Head bottleneck width (L2-normalised before the last layer).
        head_layers: Linear layers of the head MLP.
        student_temp: Student softmax temperature.
        teacher_temp: Final teacher temperature.
        teacher_temp_start: Teacher temperature at step 0.
        teacher_warmup_steps: Steps of the linear teacher-temperature warm-up.
        center_momentum: Momentum of the teacher-output centre.
        ema: Teacher EMA momentum.
        num_global: Global crops per image.
        num_local: Local crops per image.
        global_scale: Area-fraction range of global crops (of the patch grid).
        local_scale: Area-fraction range of local crops.
        lr: Default AdamW learning rate (Sparsh: 1e-4).
        weight_decay: Default weight decay (Sparsh's schedule starts at 0.04).
    """

    out_dim: int = 65536
    hidden_dim: int = 2048
    bottleneck_dim: int = 256
    head_layers: int = 3
    student_temp: float = 0.1
    teacher_temp: float = 0.07
    teacher_temp_start: float = 0.04
    teacher_warmup_steps: int = 1000
    center_momentum: float = 0.9
    ema: float = 0.998
    num_global: int = 2
    num_local: int = 8
    global_scale: tuple[float, float] = (0.48, 1.0)
    local_scale: tuple[float, float] = (0.1, 0.48)
    lr: float = 1e-4
    weight_decay: float = 0.04

    def teacher_temperature(self, step: int) -> float:
        """Teacher temperature at optimiser step ``step`` (0-based)."""
        if self.teacher_warmup_steps <= 0 or step >= self.teacher_warmup_steps:
            return self.teacher_temp
        frac = step / self.teacher_warmup_steps
        return self.teacher_temp_start + frac * (self.teacher_temp - self.teacher_temp_start)


class DINOHead(nn.Module):
    """``(N, D) -> (N, out_dim)``: GELU MLP to ``bottleneck``, L2-normalise, weight-normalised linear.

    The last layer's rows are normalised to unit length with the weight-norm gain fixed at 1
    (DINO's ``weight_g = 1``, not trained).
    """

    def __init__(
        self, in_dim: int, out_dim: int, hidden_dim: int, bottleneck_dim: int, layers: int
    ) -> None:
        super().__init__()
        if layers < 1:
            raise ValueError(f"DINOHead: layers must be >= 1, got {layers}")
        mods: list[nn.Module] = []
        dims = [in_dim] + [hidden_dim] * (layers - 1) + [bottleneck_dim]
        for i in range(layers):
            mods.append(nn.Linear(dims[i], dims[i + 1]))
            if i < layers - 1:
                mods.append(nn.GELU())
        self.mlp = nn.Sequential(*mods)
        for m in self.mlp:
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
        self.last_weight = nn.Parameter(torch.empty(out_dim, bottleneck_dim))
        nn.init.trunc_normal_(self.last_weight, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.normalize(self.mlp(x), dim=-1, eps=1e-6 if x.dtype == torch.float16 else 1e-12)
        return F.linear(x, F.normalize(self.last_weight, dim=1))


def _block_size(
    height: int, width: int, scale: tuple[float, float], g: torch.Generator
) -> tuple[int, int]:
    # Square blocks (aspect 1), as Sparsh: side ~ sqrt(area fraction * grid area), clamped to the grid.
    frac = scale[0] + float(torch.rand((), generator=g)) * (scale[1] - scale[0])
    side = max(1, int(round(math.sqrt(int(height * width * frac)))))
    return min(side, height), min(side, width)


def sample_block_masks(
    batch: int, grid: tuple[int, int], count: int, scale: tuple[float, float], g: torch.Generator
) -> torch.Tensor:
    """``(count, batch, bh * bw)`` int64 indices (row-major) of kept patch tokens.

    One block size per call (so every crop of a kind has the same token count and batches
    stack), a random position per crop and image.
    """
    h, w = grid
    bh, bw = _block_size(h, w, scale, g)
    tops = torch.randint(0, h - bh + 1, (count, batch), generator=g)
    lefts = torch.randint(0, w - bw + 1, (count, batch), generator=g)
    rows = tops[..., None, None] + torch.arange(bh)[:, None]
    cols = lefts[..., None, None] + torch.arange(bw)[None, :]
    return (rows * w + cols).reshape(count, batch, bh * bw)


def register_embedding(
    encoder: SparshEncoder, x: torch.Tensor, keep: torch.Tensor | None = None
) -> torch.Tensor:
    """Final-norm register token ``(B, D)`` of the Sparsh ViT for input ``x (B, C, H, W)``.

    ``keep (B, K)`` selects the patch tokens the transformer sees (a crop); ``None`` keeps all.
    Same computation as ``SparshEncoder.forward`` (patch embedding, fixed sine table on the
    patches, register token prepended without position) with the token selection in between.
    """
    vit = encoder.backbone
    t = vit.patch_embed(x)
    b, h, w, d = t.shape
    t = t.reshape(b, h * w, d) + sparsh_sincos_table((h, w), d, device=t.device).to(t.dtype)
    if keep is not None:
        t = t.gather(1, keep[..., None].expand(-1, -1, d))
    if vit.reg_token is None:
        raise ValueError(
            "DINO adaptation needs a Sparsh encoder with a register token (num_register_tokens >= 1)"
        )
    t = torch.cat([vit.reg_token.expand(b, -1, -1).to(t.dtype), t], dim=1)
    t = vit.norm(vit.blocks(vit.norm_pre(vit.pos_drop(t))))
    return t[:, 0]


class DINOObjective(PretrainObjective):
    """DINO self-distillation around a Sparsh encoder.

    ``forward(x (B, 6, H, W), global_masks (G, B, Kg), local_masks (L, B, Kl)) -> (loss, parts)``
    with ``parts = {"teacher_temp", "entropy"}`` (the mean entropy of the teacher targets).
    """

    encoder: SparshEncoder
    center: torch.Tensor  # (1, out_dim) buffer: the teacher outputs' running mean

    def __init__(self, encoder: SparshEncoder, config: DINOObjectiveConfig | None = None) -> None:
        super().__init__()
        if not isinstance(encoder, SparshEncoder):
            raise TypeError(
                f"DINOObjective needs a SparshEncoder (create_encoder('sparsh')), got {type(encoder).__name__}"
            )
        self.config = cfg = config or DINOObjectiveConfig()
        if cfg.num_global < 1 or cfg.num_local < 0:
            raise ValueError(
                f"DINO: need >= 1 global and >= 0 local crops, got {cfg.num_global}, {cfg.num_local}"
            )
        self.encoder = encoder
        self.head = DINOHead(
            encoder.embed_dim, cfg.out_dim, cfg.hidden_dim, cfg.bottleneck_dim, cfg.head_layers
        )
        self.teacher_encoder = copy.deepcopy(encoder)
        self.teacher_head = copy.deepcopy(self.head)
        for p in (*self.teacher_encoder.parameters(), *self.teacher_head.parameters()):
            p.requires_grad_(False)
        self.register_buffer("center", torch.zeros(1, cfg.out_dim))
        self._center_sum: torch.Tensor | None = None
        self._center_count = 0
        self._temp = cfg.teacher_temperature(0)
        self.default_lr = cfg.lr
        self.default_weight_decay = cfg.weight_decay

    def input_pipeline(
        self, color_order: ColorOrder, frame_hw: tuple[int, int], num_background_frames: int = 50
    ) -> TactilePipeline:
        return for_encoder(
            self.encoder, color_order=color_order, num_background_frames=num_background_frames
        )

    def prepare(self, x: torch.Tensor, generator: torch.Generator) -> tuple[object, ...]:
        check_images(
            x, "Sparsh frames", channels=self.encoder.config.in_chans, multiple_of=PATCH_SIZE
        )
        grid = (x.shape[-2] // PATCH_SIZE, x.shape[-1] // PATCH_SIZE)
        cfg = self.config
        g_masks = sample_block_masks(x.shape[0], grid, cfg.num_global, cfg.global_scale, generator)
        l_masks = sample_block_masks(
            x.shape[0], grid, max(cfg.num_local, 1), cfg.local_scale, generator
        )
        return x, g_masks, l_masks[: cfg.num_local]

    def schedule(self, step: int) -> None:
        """The teacher temperature of step ``step`` (0-based; warm-up, then constant)."""
        self._temp = self.config.teacher_temperature(step)

    def _embed(self, encoder: SparshEncoder, x: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        # All crops of one kind in one batched pass: (count * B, K) selections of x repeated.
        count = masks.shape[0]
        xs = x.repeat(count, 1, 1, 1)
        return register_embedding(encoder, xs, masks.reshape(count * x.shape[0], -1))

    def forward(
        self, x: torch.Tensor, global_masks: torch.Tensor, local_masks: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        cfg = self.config
        b = x.shape[0]
        student = [self.head(self._embed(self.encoder, x, global_masks))]
        if local_masks.shape[0] > 0:
            student.append(self.head(self._embed(self.encoder, x, local_masks)))
        s_out = torch.cat(student).float()
        with torch.no_grad():
            t_out = self.teacher_head(self._embed(self.teacher_encoder, x, global_masks)).float()
            targets = F.softmax((t_out - self.center) / self._temp, dim=-1)
            self._accumulate_center(t_out)
        log_s = F.log_softmax(s_out / cfg.student_temp, dim=-1)
        n_s, n_t = s_out.shape[0] // b, targets.shape[0] // b
        # (n_s, B, K) x (n_t, B, K): mean over crop pairs and images of -sum_k t log s.
        ce = -torch.einsum("tbk,sbk->tsb", targets.view(n_t, b, -1), log_s.view(n_s, b, -1))
        loss = ce.mean()
        entropy = -(targets * (targets + 1e-12).log()).sum(-1).mean()
        return loss, {"teacher_temp": torch.tensor(self._temp), "entropy": entropy.detach()}

    @torch.no_grad()
    def _accumulate_center(self, t_out: torch.Tensor) -> None:
        s = t_out.sum(0, keepdim=True)
        self._center_sum = s if self._center_sum is None else self._center_sum + s
        self._center_count += t_out.shape[0]

    @torch.no_grad()
    def update_center(self) -> None:
        """Move the centre towards the mean teacher output of the step's micro-batches,
        all-reduced over the processes (every rank then holds the same centre)."""
        if self._center_sum is None:
            return
        total = self._center_sum
        count = torch.tensor([float(self._center_count)], device=total.device)
        if dist.is_available() and dist.is_initialized():
            dist.all_reduce(total)
            dist.all_reduce(count)
        m = self.config.center_momentum
        self.center.mul_(m).add_(total / count, alpha=1.0 - m)
        self._center_sum, self._center_count = None, 0

    def update_teacher(self) -> None:
        """One EMA step of the teacher encoder and head towards the student's."""
        ema_update(
            [(self.encoder, self.teacher_encoder), (self.head, self.teacher_head)], self.config.ema
        )


@register_task("sparsh")
class DINOTask(EncoderPretrainTask):
    """Task ``sparsh``: DINO continuation from the released weights (or ``init``).

    ``encoder_kwargs: {pretrained: false}`` starts from random weights instead; with ``init``
    the hub weights are not fetched.
    """

    encoders = ("sparsh", "sparsh_small", "sparsh_base")
    objective_config_class = DINOObjectiveConfig
    objective: DINOObjective

    def build_objective(self) -> DINOObjective:
        c = self.config
        kwargs = dict(c.encoder_kwargs)
        pretrained = bool(kwargs.pop("pretrained", c.init is None))
        encoder = create_encoder(
            self.encoder_name, pretrained=pretrained and c.init is None, checkpoint=c.init, **kwargs
        )
        # The tasks' encoders are SparshEncoders; DINOObjective refuses anything else.
        return DINOObjective(cast(SparshEncoder, encoder), self.objective_config())

    def begin_step(self, step: int) -> None:
        self.objective.schedule(step)

    def end_step(self) -> None:
        self.objective.update_center()

    def after_step(self, step: int) -> None:
        self.objective.update_teacher()


__all__ = [
    "DINOHead",
    "DINOObjective",
    "DINOObjectiveConfig",
    "DINOTask",
    "register_embedding",
    "sample_block_masks",
]
