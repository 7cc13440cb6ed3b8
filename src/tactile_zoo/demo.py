"""``tactile-zoo demo``: every registered encoder x fusion pair on a real DIGIT frame.

The tactile input is the MIT-licensed DIGIT background frame shipped in ``tactile_zoo/assets``
(from facebookresearch/tacto, see ``assets/TACTO_LICENSE``), fed to both sensors through each
encoder's own preprocessing pipeline; the two camera images are seeded synthetic frames.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .assets import DIGIT_BACKGROUND, load_digit_frame
from .constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from .data.synthetic import NUM_JOINTS, SQUEEZE, GraspScript
from .observation import ObservationEncoder
from .registry import create_encoder, create_fusion, list_encoders, list_fusions
from .transforms import for_encoder

CAMERAS = ("wrist", "side")
SENSORS = ("left", "right")
CAMERA_HW = (240, 320)


def count_parameters(module: torch.nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def median_latency_ms(fn: Callable[[], object], *, warmup: int = 1, repeats: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def format_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        padded = (
            c.rjust(w) if i else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )
        return "  ".join(padded)

    return "\n".join([line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def encoder_fusion_table(
    write: Callable[[str], None], *, encoders: str = "*", fusions: str = "*"
) -> None:
    """Build every encoder x fusion pair and write a table of shapes, sizes and latency.

    ``encoders`` and ``fusions`` are fnmatch patterns over registry names. Aliases (a name
    that builds the same class with the same config as an earlier one, e.g. ``sparsh`` and
    ``sparsh_base``) are listed once, not measured twice.
    """
    frame = load_digit_frame()
    gen = torch.Generator().manual_seed(0)
    cameras = {CAMERA_PREFIX + c: torch.rand(1, 3, *CAMERA_HW, generator=gen) for c in CAMERAS}
    header = "encoder|fusion|tactile in|tactile tokens|fused tokens|params|trainable|ms/step"
    rows = []
    seen: dict[tuple[type, str], str] = {}
    torch.manual_seed(0)
    for enc_name in list_encoders(encoders):
        encoder = create_encoder(enc_name)
        identity = (type(encoder), repr(getattr(encoder, "config", enc_name)))
        if identity in seen:
            write(f"({enc_name} is an alias of {seen[identity]})\n")
            continue
        seen[identity] = enc_name
        # The bundled frame is a blank (no-contact) background, so it doubles as the background.
        tactile = for_encoder(encoder, color_order="BGR")(frame, background=frame)
        obs = dict(cameras)
        obs.update({TACTILE_PREFIX + s: tactile for s in SENSORS})
        obs[GRIPPER_CLOSED_KEY] = torch.ones(1, dtype=torch.bool)
        with torch.inference_mode():
            tactile_tokens = tuple(encoder(tactile).shape)
        for fusion_name in list_fusions(fusions):
            fusion = create_fusion(
                fusion_name,
                dim=512,
                tactile_dim=encoder.embed_dim,
                num_tactile_sensors=len(SENSORS),
            )
            model = ObservationEncoder(
                cameras=CAMERAS,
                tactile_sensors=SENSORS,
                dim=512,
                tactile_encoder=encoder,
                fusion=fusion,
            ).eval()
            with torch.inference_mode():
                tokens, _ = model(obs)
                ms = median_latency_ms(lambda model=model, obs=obs: model(obs))
            shapes = [
                "x".join(map(str, s[1:])) for s in (tactile.shape, tactile_tokens, tokens.shape)
            ]
            sizes = [
                f"{count_parameters(model, trainable) / 1e6:.2f}M" for trainable in (False, True)
            ]
            rows.append([enc_name, fusion_name, *shapes, *sizes, f"{ms:.1f}"])
    write(
        f"Observation encoders on the bundled DIGIT frame ({DIGIT_BACKGROUND}, MIT, tacto) for "
        f"sensors {SENSORS}, synthetic {CAMERA_HW[0]}x{CAMERA_HW[1]} images for cameras {CAMERAS}; "
        f"batch 1, fp32, {torch.get_num_threads()} CPU threads:\n"
    )
    write(format_table(header.split("|"), rows) + "\n")


def act_demo(write: Callable[[str], None], *, steps: int = 150, num_episodes: int = 6) -> None:
    """Train a tiny visuo-tactile ACT on synthetic grasps, then run it closed-loop.

    Writes ``num_episodes`` synthetic episodes (the bundled DIGIT frame with contact blobs that
    grow with a scripted gripper force, see :mod:`tactile_zoo.data.synthetic`) to a temporary
    folder, trains a tiny ACT (ResNet-18 cameras and touch, concat fusion, D = 64, chunk 20) on
    all but one of them for ``steps`` steps (about a minute on two CPU cores), reloads it from
    its saved folder and drives the scene of an unseen episode with temporal ensembling.
    """
    import tempfile

    from .act import ACTPolicy
    from .data.synthetic import grasp_script, make_synthetic_episodes
    from .training import RunConfig, fit
    from .training.act import ACTTask, ACTTaskConfig

    num_blank = 10
    scene = {
        "length": 60,
        "camera_hw": (48, 64),
        "tactile_hw": (80, 60),
        "num_blank_frames": num_blank,
        "cameras": CAMERAS,
        "tactile_sensors": SENSORS,
    }
    policy_config = {
        "chunk_size": 20,
        "dim_model": 64,
        "n_heads": 4,
        "dim_feedforward": 128,
        "n_encoder_layers": 2,
        "n_vae_encoder_layers": 1,
        "latent_dim": 8,
        "temporal_ensemble_coeff": 0.01,
        # A minute of training needs a larger step than the study's 1e-5.
        "lr": 3e-4,
        "backbone_lr": 1e-4,
    }
    with tempfile.TemporaryDirectory(prefix="tactile_zoo_act_demo_") as tmp:
        root = Path(tmp)
        make_synthetic_episodes(root / "episodes", num_episodes, **scene)
        task = ACTTask(
            ACTTaskConfig(
                dataset=str(root / "episodes"),
                encoder="resnet18",
                fusion="concat",
                encoder_kwargs={"img_size": [64, 48]},
                vision_pretrained=False,
                policy=policy_config,
                val_episodes=1,
                val_samples=32,
                num_background_frames=num_blank,
            )
        )
        run = RunConfig(
            output_dir=str(root / "run"),
            steps=steps,
            batch_size=8,
            val_every=max(1, steps // 3),
            log_every=max(1, steps // 10),
            checkpoint_every=0,
        )
        start = time.perf_counter()
        result = fit(task, run)
        train_s = time.perf_counter() - start
        policy = ACTPolicy.from_pretrained(result.export_dir)
        rollout = replay_closed_loop(
            policy, grasp_script(seed=10_000, **scene), num_background_frames=num_blank
        )
    losses = result.losses
    marks = sorted({0, len(losses) // 4, len(losses) // 2, 3 * len(losses) // 4, len(losses) - 1})
    step_ms = sorted(rollout.step_ms)
    write(
        f"\nACT on {num_episodes} synthetic grasp episodes of {scene['length']} steps (cameras "
        f"{CAMERAS} {scene['camera_hw'][0]}x{scene['camera_hw'][1]}, DIGIT-based sensors {SENSORS} "
        f"{scene['tactile_hw'][0]}x{scene['tactile_hw'][1]}; resnet18 touch + concat; ACT D=64, "
        f"chunk 20; {count_parameters(policy) / 1e6:.1f}M parameters):\n"
        f"  trained {steps} steps (batch 8) in {train_s:.0f} s on {torch.get_num_threads()} CPU "
        "threads; loss "
        + ", ".join(f"{losses[i]:.3f} (step {i + 1})" for i in marks)
        + "\n  validation L1 on the held-out episode: "
        + ", ".join(f"{v['val_loss']:.3f} (step {k})" for k, v in sorted(result.validation.items()))
        + f"\n  closed loop with temporal ensembling (coeff 0.01) in an unseen episode: mean joint "
        f"error {rollout.joint_error:.3f} rad (standing still: {rollout.hold_error:.3f}), gripper "
        f"command right on {100 * rollout.gripper_agreement:.0f}% of steps; select_action with "
        f"tactile preprocessing {statistics.median(step_ms):.1f} ms median, "
        f"{step_ms[int(0.9 * (len(step_ms) - 1))]:.1f} ms p90 per step\n"
    )


@dataclass
class RolloutResult:
    """A closed-loop run of a policy in a :class:`SyntheticScene`.

    Attributes:
        qpos: ``(T, 8)`` states the policy drove the scene through.
        actions: ``(T, 8)`` actions it chose.
        joint_error: Mean absolute joint deviation from the scripted demonstration (rad).
        hold_error: The same for a policy that never moves (a reference point).
        gripper_agreement: Fraction of steps whose gripper command matches the script's.
        step_ms: Per-step latency of tactile preprocessing + ``select_action``, milliseconds.
    """

    qpos: np.ndarray
    actions: np.ndarray
    joint_error: float
    hold_error: float
    gripper_agreement: float
    step_ms: list[float]


def replay_closed_loop(
    policy: Any, script: GraspScript, *, num_background_frames: int, device: str = "cpu"
) -> RolloutResult:
    """Run ``policy`` closed-loop in the scene of ``script`` and compare with the script.

    The live path of a robot: one :meth:`TactilePipeline.stream` per sensor gets
    ``num_background_frames`` blank frames first (the rollout's background), then each step
    renders the cameras and sensors from the current state, calls ``policy.select_action``
    (temporal ensembling if the policy has it), moves the joints to the action's targets and
    the gripper towards its command (rate-limited, as in the data).

    Args:
        policy: An :class:`~tactile_zoo.act.ACTPolicy` trained on episodes of this kind.
        script: The demonstration to follow (its first state is the start state).
        num_background_frames: Blank frames for each tactile stream's background.
        device: Where the policy runs.
    """
    obs_encoder = policy.obs_encoder
    scene = script.scene
    missing = [c for c in obs_encoder.cameras if c not in scene.cameras] + [
        s for s in obs_encoder.tactile_sensors if s not in scene.tactile_sensors
    ]
    if missing:
        raise ValueError(f"the policy reads streams {missing} that the scene does not render")
    streams = {}
    if obs_encoder.tactile_encoder is not None:
        pipeline = for_encoder(
            obs_encoder.tactile_encoder,
            color_order="BGR",
            num_background_frames=num_background_frames,
        )
        streams = {s: pipeline.stream() for s in obs_encoder.tactile_sensors}
        for _ in range(num_background_frames):
            for s, frame in scene.tactile(0.0).items():
                if s in streams:
                    streams[s].add_blank(frame)
    policy.eval()
    policy.reset()
    qpos = script.qpos[0].copy()
    closure = 0.0
    states, actions, step_ms = [], [], []
    for _ in range(len(script)):
        force = scene.force(closure)
        start = time.perf_counter()
        obs: dict[str, Any] = {
            CAMERA_PREFIX + c: torch.from_numpy(frame)
            .permute(2, 0, 1)[None]
            .float()
            .div_(255.0)
            .to(device)
            for c, frame in scene.images(qpos, force).items()
            if c in obs_encoder.cameras
        }
        for s, frame in scene.tactile(force).items():
            if s in streams:
                obs[TACTILE_PREFIX + s] = streams[s](frame).to(device)
        obs[STATE_KEY] = torch.from_numpy(qpos)[None].to(device)
        obs[GRIPPER_CLOSED_KEY] = torch.tensor([closure > 0.5], device=device)
        action = policy.select_action(obs)[0].float().cpu().numpy()
        step_ms.append((time.perf_counter() - start) * 1e3)
        states.append(qpos.copy())
        actions.append(action)
        closure = scene.step(closure, bool(action[-1] > 0.5))
        qpos = np.concatenate([action[:NUM_JOINTS], [1.0 - SQUEEZE * closure]]).astype(np.float32)
    realised = np.stack(states)
    chosen = np.stack(actions)
    reference = script.qpos[:, :NUM_JOINTS]
    return RolloutResult(
        qpos=realised,
        actions=chosen,
        joint_error=float(np.abs(realised[:, :NUM_JOINTS] - reference).mean()),
        hold_error=float(np.abs(reference[:1] - reference).mean()),
        gripper_agreement=float(((chosen[:, -1] > 0.5) == script.command).mean()),
        step_ms=step_ms,
    )


def run(
    write: Callable[[str], None], *, encoders: str = "*", fusions: str = "*", act_steps: int = 150
) -> None:
    """Run every section of the demo (``act_steps=0`` skips the ACT section)."""
    encoder_fusion_table(write, encoders=encoders, fusions=fusions)
    if act_steps > 0:
        act_demo(write, steps=act_steps)
