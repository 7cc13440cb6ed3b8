"""Load a policy folder with LeRobot itself and write its action chunk for given inputs.

Run with a Python that has LeRobot 0.4.4 (the test does so only when one is available)::

    python lerobot_predict.py POLICY_DIR INPUTS.safetensors OUT.safetensors [POLICY_DIR ...]

(one triple per policy: LeRobot's import is the slow part, so one process serves them all).
POLICY_DIR is read as LeRobot reads a trained policy: ``ACTPolicy.from_pretrained`` (strict,
so every weight must be there) and the pre/post-processor pipelines from their JSON files.
INPUTS holds the raw observation (``observation.images.<camera>`` in [0, 1],
``observation.state``); OUT gets ``action``, the unnormalised chunk LeRobot predicts.
"""

from __future__ import annotations

import sys

import torch
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from safetensors.torch import load_file, save_file


def main(policy_dir: str, inputs: str, out: str) -> None:
    torch.set_num_threads(1)
    policy = ACTPolicy.from_pretrained(policy_dir, strict=True)
    pre = PolicyProcessorPipeline.from_pretrained(
        policy_dir, config_filename="policy_preprocessor.json"
    )
    post = PolicyProcessorPipeline.from_pretrained(
        policy_dir,
        config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition,
        to_output=transition_to_policy_action,
    )
    raw = {k: v for k, v in load_file(inputs).items() if k.startswith("observation.")}
    policy.eval()
    with torch.no_grad():
        chunk = post(policy.predict_action_chunk(pre(raw)))
    save_file({"action": chunk.contiguous()}, out)


if __name__ == "__main__":
    args = sys.argv[1:]
    if not args or len(args) % 3:
        raise SystemExit(__doc__)
    for i in range(0, len(args), 3):
        main(*args[i : i + 3])
