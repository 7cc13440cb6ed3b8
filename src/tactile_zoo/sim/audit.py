"""Leak audit: does a task's hidden decision quantity reach a policy only through touch?

Over recorded expert episodes (:func:`~tactile_zoo.sim.experts.make_expert` with touch, seeded)
the audit fits a held-out linear probe of the task's hidden quantity (``task.hidden``: the
log of the stiffness in TouchSqueeze and PressHold, the board's height in Wipe,
:class:`~tactile_zoo.sim.insertion.Insertion`'s in-hand offset; :func:`hidden_target`) at the
task's decision steps (while the contact that the task is about lasts; for the insertion,
while the plug is carried, before any policy has acted on where it is in the hand) from four
feature sets:

- ``vision_state``: downsampled pixels of every camera plus the last ``history`` states
  (7 joint positions + finger opening) and commands (7 joint targets + gripper opening), which
  a policy sees or issued itself;
- ``tactile``: the DIGIT frames, background-subtracted (the mean of each episode's first
  ``num_background_frames`` blank frames, as the tactile pipeline does), in grey, downsampled;
- ``state``: the state and command history alone;
- ``vision``: the camera pixels alone.

The probe is ridge regression on standardised features, its regularisation chosen by
cross-validation on the training episodes; train and test are split by episode, never by
step, since steps of one episode share the hidden value. The issue's criterion for a task where
touch is necessary: ``vision_state`` R^2 <= 0.3 while ``tactile`` R^2 >= 0.8; since the
joint probe can miss a leak that one of its parts shows, the audit checks the best of the three
non-tactile probes (:data:`NON_TACTILE`) against 0.3.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, STATE_KEY, TACTILE_PREFIX
from ..transforms import DEFAULT_NUM_BACKGROUND_FRAMES
from ..transforms.steps import estimate_background
from .catalog import make_task
from .env import SimStation
from .experts import make_expert
from .insertion import Insertion
from .task_base import Task
from .tasks import PressHold, TouchSqueeze, Wipe

log = logging.getLogger(__name__)

#: The issue's thresholds: the non-tactile probe at most, the tactile probe at least.
MAX_BLIND_R2 = 0.3
MIN_TACTILE_R2 = 0.8
#: Ridge penalties tried by the cross-validation (on standardised features).
ALPHAS = tuple(float(a) for a in np.logspace(-2, 6, 17))
FEATURE_SETS = ("vision_state", "tactile", "state", "vision")
#: What the probes predict: the episode's hidden parameter, or the step's contact force.
TARGETS = ("hidden", "force")
#: The feature sets a touch-blind policy has. Each is a subset of ``vision_state``, so the best
#: of their probes is a lower bound on what cameras + state carry: one ridge penalty over
#: thousands of pixels and a hundred state values can miss what the state alone gives away.
NON_TACTILE = ("vision_state", "state", "vision")


@dataclass(frozen=True)
class ProbeResult:
    """A held-out probe fit: ``r2`` on the test episodes, the ``alpha`` the CV chose."""

    r2: float
    alpha: float
    train_episodes: int
    test_episodes: int
    train_samples: int
    test_samples: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "r2": round(self.r2, 4),
            "alpha": self.alpha,
            "train_episodes": self.train_episodes,
            "test_episodes": self.test_episodes,
            "train_samples": self.train_samples,
            "test_samples": self.test_samples,
        }


def r2_score(y: np.ndarray, pred: np.ndarray) -> float:
    """Coefficient of determination of ``pred`` against ``y`` (about ``y``'s own mean; below 0
    when the prediction is worse than that constant)."""
    ss_tot = float(((y - y.mean()) ** 2).sum())
    ss_res = float(((y - pred) ** 2).sum())
    return 1.0 - ss_res / ss_tot if ss_tot > 0 else float("nan")


class _Ridge:
    """Ridge on standardised features for many penalties at once (one thin SVD).

    ``scale`` multiplies each standardised feature (block balancing, :func:`ridge_probe`)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, scale: np.ndarray) -> None:
        self.mean = x.mean(axis=0)
        std = x.std(axis=0)
        # Constant features carry nothing; scale 1 keeps them at 0 after centring.
        self.std = np.where(std > 1e-12, std, 1.0) / scale
        self.y_mean = float(y.mean())
        u, s, vt = np.linalg.svd((x - self.mean) / self.std, full_matrices=False)
        self.s, self.vt = s, vt
        self.uty = u.T @ (y - self.y_mean)

    def predict(self, x: np.ndarray, alphas: Sequence[float]) -> np.ndarray:
        """``(len(alphas), N)`` predictions for ``x``."""
        xv = ((x - self.mean) / self.std) @ self.vt.T
        shrink = self.s[None] / (self.s[None] ** 2 + np.asarray(alphas)[:, None])
        out: np.ndarray = (shrink * self.uty[None]) @ xv.T + self.y_mean
        return out


def _episode_folds(episodes: np.ndarray, folds: int) -> list[np.ndarray]:
    return [f for f in np.array_split(episodes, min(folds, len(episodes))) if len(f)]


def ridge_probe(
    x: np.ndarray,
    y: np.ndarray,
    groups: np.ndarray,
    *,
    test_fraction: float = 0.3,
    folds: int = 5,
    alphas: Sequence[float] = ALPHAS,
    seed: int = 0,
    blocks: np.ndarray | None = None,
) -> ProbeResult:
    """Held-out R^2 of a ridge probe of ``y`` from ``x``, split by ``groups`` (episodes).

    A ``test_fraction`` of the groups (at least two) is held out; the penalty is the one with
    the best R^2 of the out-of-fold predictions over ``folds`` group-wise folds of the rest; the probe refit on all
    training groups with it is scored on the held-out groups.

    Args:
        x: ``(N, F)`` features.
        y: ``(N,)`` target.
        groups: ``(N,)`` episode id of each sample.
        blocks: ``(F,)`` block id of each feature (e.g. pixels vs state): each standardised
            feature is scaled by ``1 / sqrt(its block's size)``, so a block of thousands of
            pixels cannot drown a block of a hundred state values under one penalty.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    groups = np.asarray(groups)
    if x.ndim != 2 or y.shape != (len(x),) or groups.shape != (len(x),):
        raise ValueError(
            f"ridge_probe: expected x (N, F), y (N,), groups (N,), got {x.shape}, {y.shape}, "
            f"{groups.shape}"
        )
    unique = np.unique(groups)
    if len(unique) < 4:
        # Two held-out episodes at least (R^2 across episodes), two to cross-validate on.
        raise ValueError(f"ridge_probe: need >= 4 episodes to split, got {len(unique)}")
    if not 0 < test_fraction < 1:
        raise ValueError(f"ridge_probe: test_fraction must be in (0, 1), got {test_fraction}")
    scale = np.ones(x.shape[1])
    if blocks is not None:
        blocks = np.asarray(blocks)
        if blocks.shape != (x.shape[1],):
            raise ValueError(f"ridge_probe: blocks must be ({x.shape[1]},), got {blocks.shape}")
        _, inverse, counts = np.unique(blocks, return_inverse=True, return_counts=True)
        scale = 1.0 / np.sqrt(counts[inverse])
    rng = np.random.default_rng(seed)
    order = rng.permutation(unique)
    n_test = min(max(2, int(round(test_fraction * len(unique)))), len(unique) - 2)
    test_g, train_g = order[:n_test], order[n_test:]
    train = np.isin(groups, train_g)
    test = ~train
    # Out-of-fold predictions pooled over the folds: the target is constant within an
    # episode, so only a score over several episodes is defined.
    oof = np.zeros((len(alphas), len(y)))
    for fold in _episode_folds(train_g, folds):
        val = np.isin(groups, fold)
        oof[:, val] = _Ridge(x[train & ~val], y[train & ~val], scale).predict(x[val], alphas)
    scores = [r2_score(y[train], p[train]) for p in oof]
    best = float(alphas[int(np.argmax(scores))])
    pred_test = _Ridge(x[train], y[train], scale).predict(x[test], [best])[0]
    return ProbeResult(
        r2=r2_score(y[test], pred_test),
        alpha=best,
        train_episodes=len(train_g),
        test_episodes=len(test_g),
        train_samples=int(train.sum()),
        test_samples=int(test.sum()),
    )


def _block_mean(img: np.ndarray, factor: int) -> np.ndarray:
    h, w = img.shape[0] // factor * factor, img.shape[1] // factor * factor
    x = img[:h, :w].reshape(h // factor, factor, w // factor, factor, *img.shape[2:])
    out: np.ndarray = x.mean(axis=(1, 3))
    return out


def decision_step(task: Task, station: SimStation) -> bool:
    """Whether the current step is one of ``task``'s decision steps: the gels squeeze the
    plates (TouchSqueeze), the peg presses the platen (PressHold), the sponge the board
    (Wipe) or the gels hold the plug high above the socket (Insertion). Uses the solver's contact forces: the audit may look, the audited policy may
    not."""
    if isinstance(task, TouchSqueeze):
        touch = station.touch().values()
        return (
            all(task._plate_geoms & t.geoms for t in touch) and min(t.normal for t in touch) > 1.0
        )
    if isinstance(task, PressHold):
        return task.platen_force(station.scene, station.data) > 0.5
    if isinstance(task, Wipe):
        return task.board_force(station.scene, station.data) > 0.5
    if isinstance(task, Insertion):
        return task.deciding(station.scene, station.data, station.touch())
    raise KeyError(f"leak audit: no decision steps defined for task {task.name!r}")


def hidden_target(task: Task) -> float:
    """The audited quantity of this episode: ``task.params[task.hidden]``, its log where
    ``task.hidden_log`` (a stiffness spans a factor, a height an interval)."""
    value = float(task.params[task.hidden])
    return float(np.log(value)) if task.hidden_log else value


@dataclass
class Recording:
    """Features of the decision steps of recorded episodes, one row per sampled step."""

    features: dict[str, np.ndarray]
    #: Feature set -> ``(F,)`` block ids (pixels 0, state history 1).
    blocks: dict[str, np.ndarray]
    #: The hidden parameter (:func:`hidden_target`) and the contact force (N) of each row.
    target: np.ndarray
    force: np.ndarray
    episode: np.ndarray
    #: Which window each row belongs to: ``hold`` (evenly spaced over all the episode's
    #: decision steps) and/or ``onset`` (its first ``onset_steps`` decision steps).
    windows: dict[str, np.ndarray]
    decision_steps: list[int]


def record(
    task: str,
    episodes: int,
    seed: int,
    *,
    camera_hw: tuple[int, int] = (48, 64),
    camera_factor: int = 2,
    tactile_factor: int = 8,
    history: int = 8,
    steps_per_episode: int = 24,
    onset_steps: int = 12,
    expert: Callable[[SimStation], Any] | None = None,
    max_steps: int | None = None,
    task_options: Mapping[str, float | tuple[float, ...]] | None = None,
) -> Recording:
    """Run ``episodes`` touch-expert episodes of ``task`` (episode ``i`` from seed
    ``seed + i``) and collect the feature sets at up to ``steps_per_episode`` evenly
    spaced decision steps of each (:func:`decision_step`), the ``contact`` window, and at its
    first ``onset_steps`` decision steps, the ``onset`` window (while the touch expert is still
    closing its force loop: once it regulates, the force, and so the frames, are the same at
    every stiffness). ``expert`` builds the episodes' action source from the station
    (default: the task's touch expert). Each row has both targets (:data:`TARGETS`): the
    episode's hidden parameter (:func:`hidden_target`) and the force the task's window is on
    at that step (``task.contact_force``). ``max_steps`` ends each episode after that many
    control steps (a shorter recording where the decision steps all come before).
    ``task_options`` are settings of the task other than its defaults (``--task-option``:
    ``{"jitter": 0.0}`` fixes where the stain or the port lies)."""
    built = make_task(task, **(task_options or {}))
    station = SimStation(built, seed=seed, camera_hw=camera_hw, tactile=True)
    if not station.task.hidden:
        station.close()
        raise KeyError(f"leak audit: task {task!r} hides nothing to probe")
    policy = expert(station) if expert is not None else make_expert(station, touch=True)
    rows: dict[str, list[np.ndarray]] = {k: [] for k in FEATURE_SETS}
    targets: list[float] = []
    forces: list[float] = []
    episode_ids: list[int] = []
    in_window: dict[str, list[bool]] = {"contact": [], "onset": []}
    counts: list[int] = []
    try:
        for ep in range(episodes):
            obs = station.reset(seed=seed + ep)
            policy.reset(obs)
            blanks: dict[str, list[np.ndarray]] = {s: [] for s in station.sensors}
            backgrounds: dict[str, np.ndarray] = {}
            states = [np.asarray(obs[STATE_KEY], np.float64)] * history
            commands = [station.action] * history
            steps: list[dict[str, np.ndarray]] = []
            t = 0
            while not station.done and (max_steps is None or t < max_steps):
                action = policy(obs)
                station.apply(action)
                obs = station.observe()
                t += 1
                states = [*states[1:], np.asarray(obs[STATE_KEY], np.float64)]
                commands = [*commands[1:], station.action]
                for s in station.sensors:
                    if t <= DEFAULT_NUM_BACKGROUND_FRAMES:
                        blanks[s].append(obs[TACTILE_PREFIX + s])
                    if t == DEFAULT_NUM_BACKGROUND_FRAMES:
                        backgrounds[s] = estimate_background(np.stack(blanks[s]))
                if t <= DEFAULT_NUM_BACKGROUND_FRAMES or not decision_step(station.task, station):
                    continue
                proprio = np.concatenate([*states, *commands])
                pixels = np.concatenate(
                    [
                        _block_mean(
                            obs[CAMERA_PREFIX + c].astype(np.float32), camera_factor
                        ).ravel()
                        for c in station.cameras
                    ]
                )
                tactile = np.concatenate(
                    [
                        _block_mean(
                            (obs[TACTILE_PREFIX + s].astype(np.float32) - backgrounds[s]).mean(-1),
                            tactile_factor,
                        ).ravel()
                        for s in station.sensors
                    ]
                )
                force = station.task.contact_force(station.scene, station.data, station.touch())
                steps.append(
                    {
                        "force": np.array([force]),
                        "vision_state": np.concatenate([pixels, proprio]),
                        "tactile": tactile,
                        "state": proprio,
                        "vision": pixels,
                    }
                )
            counts.append(len(steps))
            if not steps:
                log.warning("leak audit: episode %d of %s had no decision step", ep, task)
                continue
            spread = np.linspace(0, len(steps) - 1, steps_per_episode).round().astype(int)
            onset = np.arange(min(onset_steps, len(steps)))
            for i in np.union1d(spread, onset):
                in_window["contact"].append(bool(np.isin(i, spread)))
                in_window["onset"].append(bool(i < onset_steps))
                for k in FEATURE_SETS:
                    rows[k].append(steps[i][k])
                targets.append(hidden_target(station.task))
                forces.append(float(steps[i]["force"][0]))
                episode_ids.append(ep)
    finally:
        station.close()
    if not targets:
        raise RuntimeError(f"leak audit: no decision steps in {episodes} episodes of {task}")
    features = {k: np.stack(v) for k, v in rows.items()}
    n_state = features["state"].shape[1]
    n_pixels = features["vision_state"].shape[1] - n_state
    return Recording(
        features=features,
        blocks={
            "vision_state": np.repeat([0, 1], [n_pixels, n_state]),
            "tactile": np.zeros(features["tactile"].shape[1], dtype=int),
            "state": np.ones(n_state, dtype=int),
            "vision": np.zeros(n_pixels, dtype=int),
        },
        target=np.asarray(targets),
        force=np.asarray(forces),
        episode=np.asarray(episode_ids),
        windows={k: np.asarray(v) for k, v in in_window.items()},
        decision_steps=counts,
    )


def _probe_all(rec: Recording, y: np.ndarray, seed: int, **probe_args: Any) -> dict[str, Any]:
    probes: dict[tuple[str, str], ProbeResult] = {}
    for window, rows in rec.windows.items():
        for k in FEATURE_SETS:
            probes[window, k] = ridge_probe(
                rec.features[k][rows],
                y[rows],
                rec.episode[rows],
                seed=seed,
                blocks=rec.blocks[k],
                **probe_args,
            )
    return {
        "probes": {w: {k: probes[w, k].as_dict() for k in FEATURE_SETS} for w in rec.windows},
        "criterion": {
            w: {
                f"non-tactile r2 <= {MAX_BLIND_R2}": bool(
                    max(probes[w, k].r2 for k in NON_TACTILE) <= MAX_BLIND_R2
                ),
                f"tactile r2 >= {MIN_TACTILE_R2}": probes[w, "tactile"].r2 >= MIN_TACTILE_R2,
            }
            for w in rec.windows
        },
    }


def leak_audit(task: str, episodes: int, seed: int, **kwargs: Any) -> dict[str, Any]:
    """The leak audit of ``task`` over ``episodes`` seeded touch-expert episodes.

    ``kwargs`` go to :func:`record` (``camera_hw``, ``history``, ...) except ``test_fraction``
    and ``folds``, which go to :func:`ridge_probe`. Returns, per window (``contact``,
    ``onset``), the held-out probe result of each feature set (:data:`FEATURE_SETS`) of the
    hidden parameter and whether the issue's criterion holds there (the best
    :data:`NON_TACTILE` R^2 <= 0.3 and ``tactile`` R^2 >= 0.8), the same for the contact
    force under ``"force"``, and the decision steps per episode.
    """
    probe_args = {k: kwargs.pop(k) for k in ("test_fraction", "folds") if k in kwargs}
    rec = record(task, episodes, seed, **kwargs)
    hidden = make_task(task)
    return {
        "task": task,
        "episodes": episodes,
        "seed": seed,
        "target": f"{'log ' if hidden.hidden_log else ''}{hidden.hidden}",
        "samples": {w: int(rows.sum()) for w, rows in rec.windows.items()},
        "features": {k: int(v.shape[1]) for k, v in rec.features.items()},
        "decision_steps_per_episode": rec.decision_steps,
        **_probe_all(rec, rec.target, seed, **probe_args),
        "force": {"target": "contact force (N)", **_probe_all(rec, rec.force, seed, **probe_args)},
    }
