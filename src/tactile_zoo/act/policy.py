"""The ACT policy: the :class:`~tactile_zoo.act.model.ACT` network between its processors.

How one raw observation becomes an action (``select_action``)::

    raw observation (uint8 frames, state)
      --ObservationPreprocessor (policy.preprocessor: camera conversion, tactile streams)-->
    model-ready batch of one
      --ACT (normalise state, network, z = 0; eval: the checked deployment copy)-->
    normalised chunk (1, k, A)
      --ActionPostprocessor (unnormalise, delta -> absolute)--> absolute chunk (1, k, A)
      --action queue or temporal ensembler--> action (1, A)

``select_action_from_batch`` enters at the model-ready batch (a collated
:class:`~tactile_zoo.data.EpisodeDataset` batch, or ``policy.preprocessor(raw_obs)``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ..deploy.ensemble import ChunkExecution
from ..hub import PretrainedMixin
from ..observation import ObservationEncoder
from ..registry import register_factory
from .config import ACTConfig, PreprocessorConfig
from .ensemble import TemporalEnsembler
from .fast_path import DefaultPath, FastPathMixin
from .model import ACT
from .preprocess import make_processors
from .saved import policy_from_saved, saved_kwargs

if TYPE_CHECKING:
    from .export import ExportReport

KIND = "act_policy"


class ACTPolicy(FastPathMixin, PretrainedMixin, ACT, saved_as=(KIND, "act")):
    """An :class:`~tactile_zoo.act.model.ACT` network with its saved processors, the action
    queue and temporal ensembler, and the deployment path.

    Args:
        config, obs_encoder, action_dim, state_dim: The network's (:class:`ACT`).
        preprocessor: Settings of :attr:`preprocessor`, the raw-observation path (tactile colour
            order, blank frames per background); saved with the policy.

    The policy *is* the network (``forward`` is the training loss; a saved folder keeps its
    flat key names). Call ``policy.eval()`` before a rollout and :meth:`reset` at each episode
    start. Eval-mode predictions run on the checked deployment copy of
    :mod:`tactile_zoo.act.fast_path` unless ``policy.fast_inference = False``.
    """

    def __init__(
        self,
        config: ACTConfig,
        obs_encoder: ObservationEncoder,
        action_dim: int,
        state_dim: int,
        *,
        preprocessor: PreprocessorConfig | None = None,
    ) -> None:
        super().__init__(config, obs_encoder, action_dim, state_dim)
        self._default_path = DefaultPath()
        #: Serve eval-mode predictions from the checked deployment copy (not saved).
        self.fast_inference = True
        #: Raw observation -> model-ready batch of one, exactly as the training dataset serves
        #: it; and the normalised chunk -> absolute targets in dataset units.
        self.preprocessor, self.postprocessor = make_processors(
            obs_encoder, self.config, preprocessor, self.delta_dims
        )
        #: The action queue or the temporal ensembler (:meth:`set_execution` changes it).
        c = self.config
        self.execution = ChunkExecution(
            c.temporal_ensemble_coeff, c.n_action_steps, c.chunk_size, TemporalEnsembler
        )

    @property
    def cameras(self) -> tuple[str, ...]:
        """Camera names the policy reads (``observation.images.<name>``)."""
        return tuple(self.obs_encoder.cameras)

    @property
    def tactile_sensors(self) -> tuple[str, ...]:
        """Tactile sensor names the policy reads (``observation.tactile.<name>``)."""
        return tuple(self.obs_encoder.tactile_sensors)

    @property
    def tactile_color_order(self) -> str:
        """Channel order of the raw tactile frames the policy was trained on."""
        return self.preprocessor.config.tactile_color_order

    @property
    def num_background_frames(self) -> int:
        """Blank frames per sensor that :meth:`add_blank` needs after each :meth:`reset`."""
        return self.preprocessor.config.num_background_frames

    @property
    def ready(self) -> bool:
        """Whether every tactile sensor has its background for this episode (or needs none)."""
        return self.preprocessor.ready

    def add_blank(self, raw_obs: Mapping[str, Any]) -> bool:
        """Add one blank (no contact) raw observation to every tactile sensor's background;
        returns :attr:`ready`."""
        return self.preprocessor.add_blank(raw_obs)

    @torch.inference_mode()
    def predict_action_chunk(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, chunk_size, A)`` absolute targets in dataset units for a model-ready batch
        (z = 0); in ``"delta"`` mode the predicted chunk plus the batch's state."""
        state = self._check_batch(batch, training=False)
        if self.training:
            self._warn_once(
                "train_mode",
                "ACTPolicy is in training mode during inference (dropout active); call "
                "policy.eval() before rollouts",
            )
        if self.training or not self.fast_inference:
            pred = self._run(batch, state)[0]
        else:  # the cached deployment copy (its own check for fused_for_inference copies)
            pred = self._default_path.predict(self, batch, state)
        return self.postprocessor(pred, state, self.action_mean, self.action_std)

    @torch.inference_mode()
    def select_action(self, raw_obs: Mapping[str, Any]) -> torch.Tensor:
        """``(1, A)`` absolute action for this control step from one raw observation (uint8
        ``(H, W, 3)`` frames, ``(S,)`` state), which :attr:`preprocessor` maps at every step
        (its tactile streams must see every frame). Model-ready batches go through
        :meth:`select_action_from_batch`.
        """
        batch = self.preprocessor(raw_obs, device=self.state_mean.device)
        return self.select_action_from_batch(batch)

    @torch.inference_mode()
    def select_action_from_batch(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """``(B, A)`` absolute action for this control step from a model-ready batch.

        With ``temporal_ensemble_coeff`` set, a chunk is predicted at every step and folded into
        the :class:`TemporalEnsembler`; otherwise a chunk every ``n_action_steps`` steps, its
        first ``n_action_steps`` actions in turn.
        """
        return self.execution.step(lambda: self.predict_action_chunk(batch))

    def set_execution(
        self, *, n_action_steps: int | None = None, ensemble: bool | float | None = None
    ) -> None:
        """Change how chunks are executed, not what is predicted; starts a new episode's queue.
        ``n_action_steps=K``: a forward every ``K`` steps, its first ``K`` actions (ensembling
        off). ``ensemble``: ``False`` off, ``True`` on (the current coefficient, else 0.01), or
        a coefficient. ``None`` keeps a setting; an invalid combination raises ``ValueError``.
        """
        coeff, steps = self.execution.change(n_action_steps=n_action_steps, ensemble=ensemble)
        self.config = dataclasses.replace(
            self.config, n_action_steps=steps, temporal_ensemble_coeff=coeff
        )

    @property
    def ensembler(self) -> TemporalEnsembler | None:
        """The temporal ensembler, ``None`` when chunks are queued."""
        return self.execution.ensembler

    def reset(self) -> None:
        """Start a new episode: clear the ensembler / action queue and the preprocessor's
        tactile streams (add the new episode's blank frames with :meth:`add_blank` next)."""
        self.preprocessor.reset()
        self.execution.reset()

    def export(
        self,
        out: str | Path,
        *,
        backend: str = "onnx",
        dtype: str = "fp32",
        episodes: object = None,
        tolerance: float | None = None,
    ) -> ExportReport:
        """Write this policy as a deployment package that :class:`tactile_zoo.deploy.ExportedPolicy`
        runs without torch, checked against this policy: see
        :func:`tactile_zoo.act.export.export_policy`."""
        from .export import export_policy

        return export_policy(
            self, out, backend=backend, dtype=dtype, episodes=episodes, tolerance=tolerance
        )

    def _saved_kwargs(self, arguments: Mapping[str, Any]) -> dict[str, Any]:
        """``config.json``'s arguments (kind ``act_policy``): see
        :func:`tactile_zoo.act.saved.saved_kwargs`."""
        del arguments  # each is stored as this policy holds it, resolved
        return saved_kwargs(self)


def _from_config(name: str, kwargs: dict[str, Any]) -> ACTPolicy:
    del name
    return policy_from_saved(ACTPolicy, kwargs)


register_factory(KIND, _from_config)
