"""Record demonstrations from a station and run a policy on it, here on a fake station.

Swap :class:`~tactile_zoo.rollout.FakeStation` for any :class:`~tactile_zoo.rollout.Station`
(hardware, simulator) and the rest stays as is. The fake runs on a manual clock so the example
takes no wall time; a real station uses the host clock (leave ``clock`` out).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

import tactile_zoo as tz
from tactile_zoo.act import ACTConfig, ACTPolicy
from tactile_zoo.act.preprocess import PreprocessorConfig
from tactile_zoo.data import EpisodeDataset, list_episodes
from tactile_zoo.rollout import FakeClock, FakeStation, PolicyRunner, Recorder, fake_spec


class Wiggle:
    """A scripted action source: joints swing slowly around their start, gripper open."""

    def reset(self, obs: dict) -> None:
        self.start = np.asarray(obs["observation.state"][:7], dtype=np.float64)
        self.t = 0

    def __call__(self, obs: dict) -> np.ndarray:
        self.t += 1
        return np.concatenate([self.start + 0.02 * np.sin(self.t / 10), [0.0]])


def main(workdir: Path | None = None, steps: int = 40) -> dict[str, float]:
    """Record two episodes, build a (untrained) tiny policy, run it; return a summary."""
    root = Path(workdir or tempfile.mkdtemp()) / "episodes"
    spec = fake_spec({"wrist": (24, 32, 3)}, {"left": (32, 24, 3), "right": (32, 24, 3)})
    station = FakeStation(spec, clock=FakeClock())

    # 1. Record: steps at spec.control_hz, streams older than max_age_s flagged and dropped.
    records = Recorder(station, root, task="wiggle").record_episodes(Wiggle(), 2, steps)
    assert all(r.complete for r in records) and len(list_episodes(root)) == 2

    # 2. A policy for this station (train it on `root` with the `act` task in practice).
    obs_encoder = tz.build(
        "resnet18",
        cameras=("wrist",),
        dim=32,
        vision_pretrained=False,
        encoder_kwargs={"img_size": (32, 32)},
    )
    config = ACTConfig(chunk_size=8, dim_model=32, n_heads=2, dim_feedforward=64)
    policy = ACTPolicy(
        config,
        obs_encoder,
        action_dim=spec.action_dim,
        state_dim=spec.state_dim,
        preprocessor=PreprocessorConfig(num_background_frames=5),
    )
    policy.set_normalization(EpisodeDataset(root).stats())

    # 3. Run it: background from 5 blank frames, then clamped absolute targets at 30 Hz.
    log = PolicyRunner(policy, station).run(steps)
    return {
        "recorded_steps": float(sum(r.num_written for r in records)),
        "policy_steps": float(log.num_steps),
        "held": float(log.held),
        "clamped_steps": float(log.num_clamped),
        "max_target_change": float(np.abs(np.diff(log.actions(), axis=0)).max()),
    }


if __name__ == "__main__":
    print(main())  # noqa: T201
