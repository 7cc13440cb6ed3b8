"""``torch.compile`` against eager for the ACT training step the runtime runs (``RunConfig.compile``).

    PYTHONPATH=src python benchmarks/compile_step.py [--rounds 3] [--encoder resnet18]

Two copies of the suite's ``train_step`` case (ResNet18-Concat at the study's sizes, batch 8,
channels-last, frozen BatchNorms folded, fused AdamW, clipping): one eager, one whose policy
forward goes through ``torch.compile`` as ``fit`` compiles it. Reported: the compilation time
(the first compiled step), then the eager and compiled steps alternated round by round, their
medians and the ratio ``eager / compiled``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks import cases  # noqa: E402  (the repository root is on the path from here)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--encoder", default="resnet18")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    sizes, cpu = cases.Sizes(), torch.device("cpu")
    eager, _, note = cases.train_step(args.encoder, sizes, cpu, "fp32")

    built = []
    real_build = cases.build_policy

    def keep(*a, **k):  # the compiled twin's policy, to compile its forward
        built.append(real_build(*a, **k))
        return built[-1]

    cases.build_policy = keep
    try:
        compiled, _, _ = cases.train_step(args.encoder, sizes, cpu, "fp32")
    finally:
        cases.build_policy = real_build
    policy = built[-1]
    policy.forward = torch.compile(policy.forward)  # what RunConfig.compile does to the task

    start = time.perf_counter()
    compiled()
    compile_s = time.perf_counter() - start
    compiled()
    eager()
    times: dict[str, list[float]] = {"eager": [], "compiled": []}
    for r in range(args.rounds):
        order = [("eager", eager), ("compiled", compiled)]
        for name, step in order if r % 2 else order[::-1]:
            start = time.perf_counter()
            step()
            times[name].append(round(1e3 * (time.perf_counter() - start), 1))
    medians = {k: statistics.median(v) for k, v in times.items()}
    report = {
        "case": note,
        "threads": torch.get_num_threads(),
        "first_compiled_step_s": round(compile_s, 1),
        "step_ms": times,
        "median_ms": medians,
        "eager_over_compiled": round(medians["eager"] / medians["compiled"], 3),
    }
    sys.stdout.write(json.dumps(report, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
