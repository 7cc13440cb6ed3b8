"""Median forward latency of every registered tactile encoder at its own input size.

    python benchmarks/encoders.py [--batch 2] [--repeats 10] [--bf16] [--out results.json]

Writes one JSON record per encoder (name, input shape, tokens shape, params, median ms).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from contextlib import nullcontext

import torch
from tqdm import tqdm

import tactile_zoo as tz


def measure(name: str, batch: int, repeats: int, bf16: bool) -> dict[str, object]:
    encoder = tz.create_encoder(name).eval()
    spec = encoder.input_spec
    x = torch.rand(batch, spec.channels, *spec.size)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()
    times = []
    with torch.inference_mode(), autocast:
        tokens = encoder(x)
        for _ in range(repeats):
            start = time.perf_counter()
            encoder(x)
            times.append((time.perf_counter() - start) * 1e3)
    return {
        "encoder": name,
        "input": list(x.shape),
        "tokens": list(tokens.shape),
        "params": sum(p.numel() for p in encoder.parameters()),
        "dtype": "bf16-autocast" if bf16 else "fp32",
        "threads": torch.get_num_threads(),
        "median_ms": round(statistics.median(times), 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--batch", type=int, default=2, help="frames per call (2 = both DIGITs)")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--bf16", action="store_true", help="bf16 autocast")
    parser.add_argument("--pattern", default="*", help="fnmatch filter on encoder names")
    parser.add_argument("--out", help="write the JSON list here as well")
    args = parser.parse_args()
    names = tz.list_encoders(args.pattern)
    results = [
        measure(n, args.batch, args.repeats, args.bf16)
        for n in tqdm(names, disable=not sys.stderr.isatty())
    ]
    text = json.dumps(results, indent=2)
    sys.stdout.write(text + "\n")
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
