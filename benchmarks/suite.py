"""The benchmark suite: ``python -m benchmarks run [--device cpu|cuda] [--quick | --smoke]
[--out DIR] [--threads N] [--bf16 auto|always|never] [--lerobot-python PATH | --no-lerobot]
[--groups G,...] [--encoders E,...] [--train-encoders E,...] [--fusions F,...]``.

Cases (:mod:`benchmarks.cases`), in groups (``--groups`` picks some): the matmul peak (fp32,
bf16) always; ``encoder``: every tactile encoder's forward at each batch of the preset (fp32,
bf16); ``fusion``: every fusion module; ``transform``: the tactile transform per DIGIT frame pair;
``ensembler``: the temporal-ensembler update; ``select_action``: per encoder x fusion on the
default path, plus ResNet-18's plain path, its exported package (``tactile_zoo.deploy`` on
onnxruntime's CPU provider, fp32 and int8; ``--no-exported`` skips it; int8 rows are set
against the fp32 peak) and the bf16 copies of ResNet-18 and Sparsh;
``train_step``: one ACT training step per encoder (the runtime's step; ResNet-18 also with
contiguous weights). Each record carries the median, min and max over its repeats, the FLOPs
(``FlopCounterMode``, 2 per multiply-accumulate) and the fraction of the measured peak of its
dtype.

LeRobot side by side: when a LeRobot venv's Python is found (``--lerobot-python``, else
``/tmp/lerobot-venv/bin/python`` if present, else ``lerobot`` importable here), its
``select_action`` and training step on the same four images run in that process
(:mod:`benchmarks.lerobot_peer`), interleaved with ours round by round so that load changes on a
shared machine hit both alike; otherwise skipped with a note. Each of our rows in those groups
carries LeRobot's median and the ratio ``lerobot / ours``.

bf16 is measured where the device has native bf16 (``--bf16 always`` measures it anyway: a CPU
without AVX512-BF16 / AMX emulates it, and the report says so). Presets: the full run (the
study's sizes, every encoder and fusion: long on a small CPU); ``--quick`` (two encoders, small
batches, one training step: meant for under two minutes on an idle 2-core CPU; what CI runs);
``--smoke`` (every code path at tiny sizes; its fractions of peak mean nothing, the peak
matmul is tiny). Output: a table on stdout and ``DIR/<date>-<cpu>-<mode>.json`` (schema:
:mod:`benchmarks.schema`).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import functools
import importlib.util
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

import tactile_zoo as tz
from tactile_zoo.training.speed import cpu_has_native_bf16

from . import cases
from .policy_step import matmul_peak
from .schema import SCHEMA_VERSION, validate

DEFAULT_PEER = Path("/tmp/lerobot-venv/bin/python")
#: A warm-up call longer than this (ms) is not followed by a second one.
LONG_MS = 5000.0
#: The case groups in the order they run (``--groups`` picks a subset).
GROUPS = ("encoder", "fusion", "transform", "ensembler", "select_action", "train_step")
PEER_SCRIPT = Path(__file__).with_name("lerobot_peer.py")


# --------------------------------------------------------------------------- machine


def cpu_model() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
        found = re.search(r"^model name\s*:\s*(.+)$", text, re.MULTILINE)
        if found:
            return found.group(1).strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cpu_flags() -> list[str]:
    probes = ("avx2", "avx512", "avx512_bf16", "amx_tile", "amx_fp16", "vnni")
    return [p for p in probes if bool(getattr(torch.cpu, f"_is_{p}_supported", lambda: False)())]


def machine_info(device: torch.device) -> dict[str, Any]:
    return {
        "cpu": cpu_model(),
        "cpu_flags": cpu_flags(),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "load_average": [round(os.getloadavg()[0], 2)],
        "python": platform.python_version(),
    }


def has_native_bf16(device: torch.device) -> bool:
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return cpu_has_native_bf16()


# --------------------------------------------------------------------------- timing


class Timed:
    """A step timed in rounds: ``run(n)`` appends ``n`` latencies (ms) after one warm-up."""

    def __init__(self, step: Callable[[], object], device: torch.device) -> None:
        self.step = step
        self.sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        self.times: list[float] = []
        self.first_ms = 0.0

    def warm(self) -> float:
        """Untimed calls (the first builds caches and oneDNN primitives): a second one unless
        the first took over :data:`LONG_MS`; returns the last one's ms."""
        for _ in range(2):
            start = time.perf_counter()
            self.step()
            self.sync()
            self.first_ms = (time.perf_counter() - start) * 1e3
            if self.first_ms > LONG_MS:
                break
        return self.first_ms

    def run(self, repeats: int) -> None:
        for _ in range(repeats):
            start = time.perf_counter()
            self.step()
            self.sync()
            self.times.append((time.perf_counter() - start) * 1e3)


class Peer:
    """The LeRobot peer process (:mod:`benchmarks.lerobot_peer`)."""

    def __init__(self, python: str, threads: int) -> None:
        self.threads = threads
        self.proc = subprocess.Popen(
            [python, str(PEER_SCRIPT)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.version = str(self.ask({"cmd": "info"}).get("lerobot"))

    def ask(self, msg: dict[str, Any]) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(msg) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the LeRobot peer exited (see its stderr above)")
        return json.loads(line)

    def close(self) -> None:
        with contextlib.suppress(RuntimeError, BrokenPipeError):
            self.ask({"cmd": "quit"})
        self.proc.wait(timeout=30)


class PeerStep:
    """One LeRobot case timed in the peer, with :class:`Timed`'s interface."""

    def __init__(self, peer: Peer, spec: dict[str, Any]) -> None:
        self.peer = peer
        answer = peer.ask({"cmd": "setup", "threads": peer.threads, **spec})
        self.id, self.gflop = answer["id"], answer["gflop"]
        self.times: list[float] = []

    def warm(self) -> float:
        """As :meth:`Timed.warm`."""
        ms = float(self.peer.ask({"cmd": "time", "id": self.id, "repeats": 1})["times_ms"][0])
        if ms <= LONG_MS:
            ms = float(self.peer.ask({"cmd": "time", "id": self.id, "repeats": 1})["times_ms"][0])
        return ms

    def run(self, repeats: int) -> None:
        answer = self.peer.ask({"cmd": "time", "id": self.id, "repeats": repeats, "warmup": 0})
        self.times.extend(answer["times_ms"])


def find_peer(arg: str | None) -> tuple[str | None, str]:
    if arg:
        return (arg, f"LeRobot peer: {arg}") if Path(arg).exists() else (None, f"{arg} not found")
    if DEFAULT_PEER.exists():
        return str(DEFAULT_PEER), f"LeRobot peer: {DEFAULT_PEER}"
    try:
        import lerobot  # noqa: F401
    except ImportError:
        return None, (
            "LeRobot not found (no /tmp/lerobot-venv/bin/python, lerobot not importable): "
            "side-by-side skipped; pass --lerobot-python PATH"
        )
    return sys.executable, "LeRobot importable in this environment"


# --------------------------------------------------------------------------- the run


class Suite:
    def __init__(self, args: argparse.Namespace, sizes: cases.Sizes, device: torch.device):
        self.args, self.sizes, self.device = args, sizes, device
        self.results: list[dict[str, Any]] = []
        self.notes: list[str] = []
        self.peaks: dict[str, float | None] = {}
        self.peer: Peer | None = None
        self.bf16 = args.bf16 == "always" or (args.bf16 == "auto" and has_native_bf16(device))
        self.groups = set(args.groups.split(",")) if args.groups else set(GROUPS)

    def log(self, text: str) -> None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()

    def repeats_for(self, first_ms: float) -> int:
        budget = self.sizes.case_budget_s * 1e3
        return max(1, min(self.sizes.max_repeats, int(budget / max(first_ms, 1e-3))))

    def record(
        self,
        group: str,
        name: str,
        dtype: str,
        batch: int,
        timed: Any,
        gflop: float | None,
        note: str | None,
        lerobot: Any = None,
    ) -> None:
        times = timed.times
        median = statistics.median(times)
        row = {
            "group": group,
            "name": name,
            "dtype": dtype,
            "batch": batch,
            "median_ms": round(median, 3),
            "min_ms": round(min(times), 3),
            "max_ms": round(max(times), 3),
            "repeats": len(times),
            "gflop": None if gflop is None else _sig(gflop),
            "fraction_of_peak": None,  # set by finish(), against the best peak seen
            "lerobot_median_ms": None,
            "speedup_vs_lerobot": None,
            "note": note,
        }
        if lerobot is not None and lerobot.times:
            theirs = statistics.median(lerobot.times)
            row["lerobot_median_ms"] = round(theirs, 3)
            row["speedup_vs_lerobot"] = round(theirs / median, 3)
        self.results.append(row)
        self.log(f"  {group:14s} {name:28s} {dtype:5s} b{batch:<3d} {median:10.2f} ms")

    def simple(self, group: str, name: str, dtype: str, batch: int, build: Callable) -> None:
        try:
            step, gflop, note = build()
        except Exception as err:  # one failing case must not lose the whole run
            self.notes.append(f"{group} {name} {dtype}: failed to build: {err!r}")
            self.log(f"  {group} {name}: FAILED {err!r}")
            return
        timed = Timed(step, self.device)
        timed.run(self.repeats_for(timed.warm()))
        self.record(group, name, dtype, batch, timed, gflop, note)

    def interleaved(
        self,
        group: str,
        variants: list[tuple[str, str, int, Callable]],
        peer_spec: dict[str, Any] | None,
    ) -> None:
        """Our variants and (when there is a peer) LeRobot's step, round by round."""
        built = []
        for name, dtype, batch, build in variants:
            try:
                step, gflop, note = build()
            except Exception as err:
                self.notes.append(f"{group} {name} {dtype}: failed to build: {err!r}")
                continue
            built.append((name, dtype, batch, Timed(step, self.device), gflop, note))
        theirs = None
        if self.peer is not None and peer_spec is not None:
            theirs = PeerStep(self.peer, peer_spec)
        timers = [b[3] for b in built] + ([theirs] if theirs is not None else [])
        if not timers:
            return
        # Each timer fills its own budget, spread evenly over the rounds.
        per_round = [max(1, self.repeats_for(t.warm()) // self.sizes.rounds) for t in timers]
        for _ in range(self.sizes.rounds):
            for t, n in zip(timers, per_round, strict=True):
                t.run(n)
        for name, dtype, batch, timed, gflop, note in built:
            self.record(group, name, dtype, batch, timed, gflop, note, theirs)
        if theirs is not None:
            self.record(
                group, "lerobot", "fp32", peer_spec["batch"], theirs, theirs.gflop,
                f"LeRobot {self.peer.version} ACT, 4 cameras (ResNet-18 each)",
            )  # fmt: skip

    def dtypes(self) -> list[str]:
        return ["fp32", "bf16"] if self.bf16 else ["fp32"]

    def run(self) -> None:
        s, dev = self.sizes, self.device
        self.log("matmul peak")
        self.peaks["fp32"] = matmul_peak(torch.float32, n=s.peak_n, device=dev)
        self.peaks["bf16"] = (
            matmul_peak(torch.bfloat16, n=s.peak_n, device=dev) if self.bf16 else None
        )
        if not self.bf16:
            self.notes.append(
                "bf16 not measured: this device has no native bf16 (AVX512-BF16 / AMX on the "
                "CPU) or --bf16 never; the runtime refuses amp='bf16' there (--bf16 always "
                "measures the emulation)"
            )
        elif not has_native_bf16(dev):
            self.notes.append(
                "bf16 measured on a device without native bf16 (--bf16 always): emulated, "
                "expect it slower than fp32"
            )
        for group in GROUPS:
            if group in self.groups:
                self.log(group)
                getattr(self, f"run_{group}")()
        self.finish()

    def finish(self) -> None:
        """The peaks measured again (the best of both runs is the machine's capability: on a
        shared machine the load differs) and every row's fraction of its dtype's peak."""
        self.log("matmul peak, again")
        first = dict(self.peaks)
        for dtype, torch_dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
            if first.get(dtype) is not None:
                again = matmul_peak(torch_dtype, n=self.sizes.peak_n, device=self.device)
                self.peaks[dtype] = max(first[dtype] or 0.0, again)
                self.notes.append(
                    f"{dtype} matmul peak: {first[dtype]:.1f} GFLOP/s before the cases, "
                    f"{again:.1f} after; fractions use the higher"
                )
        for row in self.results:
            # int8 has no matmul peak of its own here: its rows are set against fp32's, the
            # precision they replace (a fraction above 1 is what int8 buys).
            peak = self.peaks.get("fp32" if row["dtype"] == "int8" else row["dtype"])
            if row["gflop"] is not None and peak:
                rate = row["gflop"] / (row["median_ms"] / 1e3)
                row["fraction_of_peak"] = _sig(rate / peak)

    def encoders(self) -> list[str]:
        return list(self.sizes.encoders or tz.list_encoders())

    def run_encoder(self) -> None:
        s, dev = self.sizes, self.device
        for name in self.encoders():
            for b in s.encoder_batches:
                for dt in self.dtypes():
                    build = functools.partial(cases.encoder_forward, name, b, dt, s, dev)
                    self.simple("encoder", name, dt, b, build)

    def run_fusion(self) -> None:
        s, dev = self.sizes, self.device
        for fusion in s.fusions or tz.list_fusions():
            build = functools.partial(cases.fusion_forward, fusion, s, dev)
            self.simple("fusion", fusion, "fp32", 1, build)

    def run_transform(self) -> None:
        s, dev = self.sizes, self.device
        for name in self.encoders():
            self.simple(
                "transform", name, "fp32", 1, lambda n=name: cases.tactile_transform(n, s, dev)
            )

    def run_ensembler(self) -> None:
        s, dev = self.sizes, self.device
        self.simple(
            "ensembler", "temporal_ensembler", "fp32", 1, lambda: cases.ensembler_update(s, dev)
        )

    def peer_spec(self, kind: str, batch: int) -> dict[str, Any]:
        s = self.sizes
        act = cases.ACTConfig(**s.act)
        overrides = {
            k: v for k, v in s.act.items() if k not in ("chunk_size", "n_vae_encoder_layers")
        }
        return {
            "kind": kind,
            "batch": batch,
            "frame_hw": list(s.frame_hw),
            "images": 4,
            "chunk": act.chunk_size,
            "state_dim": cases.STATE_DIM,
            "action_dim": cases.ACTION_DIM,
            "overrides": overrides,
        }

    def run_select_action(self) -> None:
        """Every encoder x fusion on the default path, ResNet-18's plain path, ResNet-18's and
        Sparsh's bf16 copy (where bf16 is measured); interleaved with LeRobot's."""
        s, dev = self.sizes, self.device
        fusions = list(s.select_fusions or tz.list_fusions())
        select: list[tuple[str, str, int, Callable]] = [
            ("vision_only", "fp32", 1, lambda: cases.select_action(None, "concat", s, dev))
        ]
        for e in self.encoders():
            for f in fusions:
                select.append(
                    (f"{e}+{f}", "fp32", 1, lambda e=e, f=f: cases.select_action(e, f, s, dev))
                )
        f = fusions[0]
        if "resnet18" in self.encoders():
            select.append(
                (f"resnet18+{f} (plain)", "fp32", 1,
                 lambda: cases.select_action("resnet18", f, s, dev, "plain"))
            )  # fmt: skip
        if "resnet18" in self.encoders() and dev.type == "cpu" and not self.args.no_exported:
            for dtype in ("fp32", "int8"):
                select.append(
                    (f"resnet18+{f} (onnx {dtype})", dtype, 1,
                     lambda dtype=dtype: cases.exported_select_action("resnet18", f, s, dev, dtype))
                )  # fmt: skip
            if importlib.util.find_spec("openvino") is not None:  # the extra openvino
                for dtype in ("fp32", "int8"):
                    select.append(
                        (f"resnet18+{f} (openvino {dtype})", dtype, 1,
                         lambda dtype=dtype: cases.exported_select_action(
                             "resnet18", f, s, dev, dtype, backend="openvino"))
                    )  # fmt: skip
        for e in [e for e in ("resnet18", "sparsh") if e in self.encoders()]:
            if self.bf16:
                select.append(
                    (f"{e}+{f} (bf16 copy)", "bf16", 1,
                     lambda e=e, f=f: cases.select_action(e, f, s, dev, "bf16"))
                )  # fmt: skip
        self.interleaved("select_action", select, self.peer_spec("select", 1))

    def run_train_step(self) -> None:
        s, dev = self.sizes, self.device
        train: list[tuple[str, str, int, Callable]] = []
        encoders = list(s.train_encoders or self.encoders())
        for e in encoders:
            for dt in self.dtypes():
                train.append(
                    (e, dt, s.train_batch, lambda e=e, dt=dt: cases.train_step(e, s, dev, dt))
                )
        if (
            s.train_contiguous and "resnet18" in encoders
        ):  # what channels_last and the BatchNorm fold buy (the runtime's defaults are on)
            train.append(
                ("resnet18 (contiguous)", "fp32", s.train_batch,
                 lambda: cases.train_step("resnet18", s, dev, "fp32", channels_last=False))
            )  # fmt: skip
            train.append(
                ("resnet18 (BatchNorm unfolded)", "fp32", s.train_batch,
                 lambda: cases.train_step("resnet18", s, dev, "fp32", fold_frozen_bn=False))
            )  # fmt: skip
        self.interleaved("train_step", train, self.peer_spec("train", s.train_batch))


def _sig(x: float, digits: int = 4) -> float:
    """``x`` to ``digits`` significant digits (a tiny case's GFLOP keeps its precision)."""
    return float(f"{x:.{digits}g}")


def table(results: list[dict[str, Any]]) -> str:
    head = (
        f"{'group':14s} {'case':30s} {'dtype':5s} {'batch':>5s} {'median ms':>11s} {'min':>9s} "
        f"{'GFLOP':>8s} {'peak%':>6s} {'vs LeRobot':>10s}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        gflop = "" if r["gflop"] is None else f"{r['gflop']:.2f}"
        frac = "" if r["fraction_of_peak"] is None else f"{100 * r['fraction_of_peak']:.0f}"
        vs = "" if r["speedup_vs_lerobot"] is None else f"{r['speedup_vs_lerobot']:.2f}x"
        lines.append(
            f"{r['group']:14s} {r['name']:30s} {r['dtype']:5s} {r['batch']:5d} "
            f"{r['median_ms']:11.2f} {r['min_ms']:9.2f} {gflop:>8s} {frac:>6s} {vs:>10s}"
        )
    return "\n".join(lines)


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:40]


def main(argv: list[str] | None = None) -> int:  # noqa: PLR0915  a flat script of flags
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the suite")
    run.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="a short run (what CI runs)")
    mode.add_argument("--smoke", action="store_true", help="every code path at tiny sizes")
    run.add_argument("--out", default="benchmarks/results", help="folder of the JSON report")
    run.add_argument("--threads", type=int, default=None, help="torch threads (both sides)")
    run.add_argument("--bf16", choices=("auto", "always", "never"), default="auto")
    run.add_argument("--lerobot-python", default=None, help="Python of a LeRobot venv")
    run.add_argument("--no-lerobot", action="store_true", help="skip the side-by-side")
    run.add_argument(
        "--no-exported",
        action="store_true",
        help="skip the exported ONNX package (tactile_zoo.deploy) in select_action",
    )
    run.add_argument("--encoders", default=None, help="comma-separated subset of encoders")
    run.add_argument(
        "--train-encoders", default=None, help="encoders of the training step (default: --encoders)"
    )
    run.add_argument(
        "--fusions", default=None, help="comma-separated fusions crossed with the encoders"
    )
    run.add_argument("--groups", default=None, help=f"comma-separated subset of {','.join(GROUPS)}")
    args = parser.parse_args(argv)
    unknown = set(args.groups.split(",")) - set(GROUPS) if args.groups else set()
    if unknown:
        parser.error(f"--groups: unknown {sorted(unknown)}; choose from {', '.join(GROUPS)}")

    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available")
    mode_name = "smoke" if args.smoke else "quick" if args.quick else "full"
    sizes = cases.PRESETS[mode_name]
    if args.encoders:
        sizes = cases.Sizes(**{**vars(sizes), "encoders": tuple(args.encoders.split(","))})
    if args.train_encoders:
        chosen = tuple(args.train_encoders.split(","))
        sizes = cases.Sizes(**{**vars(sizes), "train_encoders": chosen})
    if args.fusions:
        sizes = cases.Sizes(**{**vars(sizes), "select_fusions": tuple(args.fusions.split(","))})
    torch.manual_seed(0)
    start = time.perf_counter()
    machine = machine_info(device)
    suite = Suite(args, sizes, device)
    lerobot = {"available": False, "note": "skipped (--no-lerobot)", "version": None}
    if not args.no_lerobot:
        python, note = find_peer(args.lerobot_python)
        lerobot["note"] = note
        if python is not None and device.type == "cpu":
            suite.peer = Peer(python, torch.get_num_threads())
            lerobot.update(available=True, version=suite.peer.version)
        elif python is not None:
            lerobot["note"] = "LeRobot peer runs on the CPU only; skipped for --device cuda"
    try:
        suite.run()
    finally:
        if suite.peer is not None:
            suite.peer.close()
    machine["load_average"].append(round(os.getloadavg()[0], 2))
    report = {
        "schema_version": SCHEMA_VERSION,
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "mode": mode_name,
        "device": str(device),
        "machine": machine,
        "sizes": json.loads(json.dumps(vars(sizes))),
        "peak_gflop_per_s": {k: None if v is None else round(v, 1) for k, v in suite.peaks.items()},
        "lerobot": lerobot,
        "results": suite.results,
        "notes": suite.notes,
        "wall_s": round(time.perf_counter() - start, 1),
    }
    validate(report)
    sys.stdout.write(table(report["results"]) + "\n")
    for note in report["notes"]:
        sys.stdout.write(f"note: {note}\n")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    day = report["created_utc"][:10]
    path = out / f"{day}-{slug(machine['cpu'])}-{mode_name}.json"
    path.write_text(json.dumps(report, indent=1) + "\n")
    sys.stdout.write(f"wrote {path} ({report['wall_s']} s)\n")
    return 0
