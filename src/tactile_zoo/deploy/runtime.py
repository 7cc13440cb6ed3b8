"""`ExportedPolicy`: an exported package run by onnxruntime, no torch.

The same raw-observation interface as :class:`tactile_zoo.act.ACTPolicy`::

    policy = ExportedPolicy("pkg/")                 # providers=["CUDAExecutionProvider", ...]
    policy.reset()
    for obs in blank_observations:                  # each sensor's background
        policy.add_blank(obs)
    action = policy.select_action(raw_obs)          # (1, A) absolute targets, float32 numpy

Inside: the numpy preprocessing (:mod:`.preprocess`), state normalisation, the graph
(normalised inputs -> normalised chunk), unnormalisation, delta -> absolute, then the action
queue or temporal ensembling (:mod:`.ensemble`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..constants import CAMERA_PREFIX, GRIPPER_CLOSED_KEY, STATE_KEY, TACTILE_PREFIX
from ..validation import check_raw_observation
from .ensemble import ChunkExecution, TemporalEnsembler
from .package import STATE_INPUT, read_package_config
from .preprocess import TactilePipeline, TactileStream, camera_input, uint8_frame

logger = logging.getLogger(__name__)


def _onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "running an exported policy needs onnxruntime: pip install 'tactile-zoo[deploy]'"
        ) from err
    return onnxruntime


def _openvino() -> Any:
    try:
        import openvino
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "this package runs on OpenVINO (backend 'openvino'): pip install "
            "'tactile-zoo[openvino]', or export it again with backend='onnx'"
        ) from err
    return openvino


class _OpenVINOSession:
    """The part of onnxruntime's ``InferenceSession`` the policy uses, on OpenVINO's CPU plugin.

    fp32 inference is asked for explicitly: on CPUs with AVX512-BF16 or AMX the plugin's default
    precision hint is bf16, which the fp32 export check (1e-5 of the action std) would refuse.
    """

    def __init__(self, model: Path, device: str, threads: int | None) -> None:
        ov = _openvino()
        config: dict[str, Any] = {"INFERENCE_PRECISION_HINT": "f32"}
        if threads is not None:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        core = ov.Core()
        self._compiled = core.compile_model(core.read_model(str(model)), device, config)
        self._request = self._compiled.create_infer_request()
        self.input_names = [port.get_any_name() for port in self._compiled.inputs]

    def run(self, outputs: None, feed: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        del outputs  # the graph has one output
        result = self._request.infer(dict(feed))
        return [np.asarray(result[self._compiled.output(0)])]


class ExportedPolicy:
    """A policy package from ``tactile-zoo export`` / ``ACTPolicy.export``.

    Args:
        path: The package folder (``config.json`` + ``model.onnx``).
        providers: onnxruntime execution providers in order of preference (default: the CPU
            one), e.g. ``["CUDAExecutionProvider", "CPUExecutionProvider"]``; for a package of
            backend ``"openvino"``, the OpenVINO device (default ``"CPU"``).
        threads: Intra-op threads of the CPU provider or plugin (``None``: the runtime's
            default, one per physical core).
    """

    def __init__(
        self,
        path: str | Path,
        providers: Sequence[Any] | None = None,
        *,
        threads: int | None = None,
    ) -> None:
        self.path = Path(path)
        self.config = cfg = read_package_config(self.path)
        model = self.path / cfg["model_file"]
        self.session: Any
        if cfg["backend"] == "openvino":
            listed = [providers] if isinstance(providers, str) else list(providers or ())
            device = str(listed[0]) if listed else "CPU"
            self.session = _OpenVINOSession(model, device, threads)
            self.input_names = list(self.session.input_names)
        else:
            ort = _onnxruntime()
            options = ort.SessionOptions()
            options.log_severity_level = 3  # errors only, not the optimiser's constant folding
            if threads is not None:
                options.intra_op_num_threads = int(threads)
            self.session = ort.InferenceSession(
                str(model),
                sess_options=options,
                providers=list(providers) if providers is not None else ["CPUExecutionProvider"],
            )
            self.input_names = [i.name for i in self.session.get_inputs()]
        if self.input_names != list(cfg["inputs"]):
            raise ValueError(
                f"{self.path}: the graph's inputs {self.input_names} differ from config.json's "
                f"{cfg['inputs']}"
            )
        self.camera_sizes = {str(c): tuple(int(v) for v in hw) for c, hw in cfg["cameras"].items()}
        tactile = cfg.get("tactile")
        self._tactile = tactile
        self.streams: dict[str, TactileStream] = {}
        if tactile is not None:
            pipeline = TactilePipeline(
                tactile["spec"], tactile["color_order"], tactile["num_background_frames"]
            )
            self.streams = {s: TactileStream(pipeline) for s in tactile["sensors"]}
        self.uses_gripper_state = GRIPPER_CLOSED_KEY in self.input_names
        norm = cfg["normalization"]
        self.state_mean, self.state_std, self.action_mean, self.action_std = (
            np.asarray(norm[k], dtype=np.float32)
            for k in ("state_mean", "state_std", "action_mean", "action_std")
        )
        self.state_dim, self.action_dim = int(cfg["state_dim"]), int(cfg["action_dim"])
        self.chunk_size = int(cfg["chunk_size"])
        self.delta_dims = int(cfg["delta_dims"]) if cfg["action_mode"] == "delta" else 0
        self.execution = ChunkExecution(
            cfg.get("temporal_ensemble_coeff"),
            int(cfg["n_action_steps"]),
            self.chunk_size,
            TemporalEnsembler,
        )

    # The members rollout.PolicyRunner reads (its RolloutPolicy protocol).
    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self.camera_sizes)

    @property
    def tactile_sensors(self) -> tuple[str, ...]:
        return tuple(self.streams)

    @property
    def tactile_color_order(self) -> str:
        return str(self._tactile["color_order"]) if self._tactile else "BGR"

    @property
    def num_background_frames(self) -> int:
        return int(self._tactile["num_background_frames"]) if self._tactile else 1

    @property
    def ready(self) -> bool:
        return all(s.ready for s in self.streams.values())

    def reset(self) -> None:
        """Start an episode: clear the streams (add blank frames next), ensembler and queue."""
        for stream in self.streams.values():
            stream.reset()
        self.execution.reset()

    def add_blank(self, raw_obs: Mapping[str, Any]) -> bool:
        """One blank (no contact) observation into every sensor's background; returns
        :attr:`ready`."""
        for s, stream in self.streams.items():
            key = TACTILE_PREFIX + s
            if key not in raw_obs:
                raise KeyError(f"add_blank: the observation has no {key!r} (got {sorted(raw_obs)})")
            stream.add_blank(uint8_frame(raw_obs[key], key))
        return self.ready

    def preprocess(self, raw_obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """One raw observation -> the graph's inputs (batch of one); advances the streams."""
        check_raw_observation(
            raw_obs, self.camera_sizes, self.streams, gripper=self.uses_gripper_state
        )
        feed: dict[str, np.ndarray] = {}
        for cam, size in self.camera_sizes.items():
            key = CAMERA_PREFIX + cam
            feed[key] = camera_input(raw_obs[key], key, size)[None]
        for s, stream in self.streams.items():
            key = TACTILE_PREFIX + s
            if not stream.ready:
                raise ValueError(
                    f"{key}: no background yet ({stream.num_blank} of "
                    f"{self.num_background_frames} blank frames): at each episode start call "
                    "policy.reset(), then policy.add_blank(raw_obs) for "
                    f"{self.num_background_frames} observations without contact"
                )
            feed[key] = stream(uint8_frame(raw_obs[key], key))
        if self.uses_gripper_state:
            flag = np.asarray(raw_obs[GRIPPER_CLOSED_KEY])
            if flag.size != 1:
                raise ValueError(f"{GRIPPER_CLOSED_KEY}: expected one flag, got shape {flag.shape}")
            feed[GRIPPER_CLOSED_KEY] = flag.reshape(1).astype(bool)
        feed[STATE_KEY] = self._state(raw_obs[STATE_KEY])
        return feed

    def _state(self, value: object) -> np.ndarray:
        state = np.asarray(value.numpy() if hasattr(value, "numpy") else value, dtype=np.float32)
        if state.ndim == 1:
            state = state[None]
        if state.ndim != 2 or state.shape[1] != self.state_dim:
            raise ValueError(
                f"{STATE_KEY}: expected a ({self.state_dim},) state vector, got shape {state.shape}"
            )
        return state

    def predict_from_batch(self, batch: Mapping[str, Any]) -> np.ndarray:
        """``(B, k, A)`` absolute targets for model-ready inputs (the keys of
        :meth:`preprocess`; ``observation.state`` in dataset units)."""
        state = self._state(batch[STATE_KEY])
        feed = {k: np.ascontiguousarray(batch[k]) for k in self.input_names if k != STATE_INPUT}
        feed[STATE_INPUT] = (state - self.state_mean) / self.state_std
        (pred,) = self.session.run(None, feed)
        chunk = np.asarray(pred, dtype=np.float32) * self.action_std + self.action_mean
        if self.delta_dims:
            chunk[..., : self.delta_dims] += state[:, None, : self.delta_dims]
        return chunk

    def predict_action_chunk(self, raw_obs: Mapping[str, Any]) -> np.ndarray:
        """``(1, k, A)`` absolute targets from one raw observation (advances the streams)."""
        return self.predict_from_batch(self.preprocess(raw_obs))

    def select_action(self, raw_obs: Mapping[str, Any]) -> np.ndarray:
        """``(1, A)`` absolute action for this control step from one raw observation."""
        batch = self.preprocess(raw_obs)
        return self.execution.step(lambda: self.predict_from_batch(batch))

    def set_execution(
        self, *, n_action_steps: int | None = None, ensemble: bool | float | None = None
    ) -> None:
        """Change how chunks are executed, as :meth:`tactile_zoo.act.ACTPolicy.set_execution`:
        ``n_action_steps=K`` a forward every ``K`` steps, its first ``K`` actions (ensembling
        off); ``ensemble=False`` ensembling off; ``ensemble=True`` on (the current
        coefficient, else 0.01; one action per forward); a number: on with that coefficient.
        ``None`` keeps a setting; starts a new episode's queue. The rule is
        :meth:`.ensemble.ChunkExecution.change`, the PyTorch policy's.

        Raises:
            ValueError: ``K`` outside ``[1, chunk_size]``, ensembling with ``K > 1``, or a
                coefficient that is not finite or gives weights beyond float32.
        """
        self.execution.change(n_action_steps=n_action_steps, ensemble=ensemble)

    @property
    def n_action_steps(self) -> int:
        """Actions executed per forward (1 while ensembling)."""
        return int(self.execution.n_action_steps)

    @property
    def ensembler(self) -> TemporalEnsembler | None:
        """The temporal ensembler, ``None`` when chunks are queued."""
        return self.execution.ensembler
