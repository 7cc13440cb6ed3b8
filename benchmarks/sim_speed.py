"""Speed of the simulated station: the DIGIT image cost per frame and env steps per second.

    PYTHONPATH=src python benchmarks/sim_speed.py --out benchmarks/results/sim_speed.json

Targets (issue 13): a tactile image < 1.5 ms (``shader_by_stride`` times the shader at
shading strides 2 and 4, alternated); >= 80 env steps/s with both cameras and both
DIGIT frames at 240x320 (fast mode, collision meshes drawn). Each env step of the scripted
TouchSqueeze expert is timed in three parts: physics (``apply``: 17 substeps, the stage
detectors, the contact forces), camera renders and DIGIT frames (``observe``). The expert's
own IK is excluded (a policy replaces it). ``observe_threads`` times ``observe`` as the
station runs it (each camera renders on its own thread while the DIGIT frames are shaded)
against the same work done serially, alternated step by step on the same states. The load
average is recorded: on a shared machine other processes slow every wall-clock number here, so
each is reported twice: wall time and this process's CPU time (``time.process_time``: all its
threads, llvmpipe's included).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def tactile_cost(station, frames: int) -> dict[str, float]:
    """Per-frame ms of the shader alone and of the whole DIGIT frame (sensor read, gel
    indentation, shader), on the gel state of a squeezed block (the contact the tasks make)."""
    depth = station.gel_depth("left")
    shader = station._shaders["left"]
    out = {}
    for name, fn in (
        ("shader_ms", lambda: shader.render(depth)),
        ("frame_ms", lambda: station.tactile_frame("left")),
    ):
        fn()
        times, cpu = [], []
        for _ in range(frames):
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            times.append((time.perf_counter() - start) * 1e3)
            cpu.append((time.process_time() - start_cpu) * 1e3)
        out[name] = round(statistics.median(times), 3)
        out[name.replace("_ms", "_p90_ms")] = round(float(np.percentile(times, 90)), 3)
        out[name.replace("_ms", "_cpu_ms")] = round(float(np.mean(cpu)), 3)
    out["contact_depth_max_mm"] = round(float(depth.max()) * 1e3, 3)
    out["shader_by_stride"] = shader_strides(depth, frames)
    return out


def shader_strides(depth: np.ndarray, frames: int, strides: tuple[int, ...] = (2, 4)) -> dict:
    """Median ms of the shader at each shading stride (frame pixels per shading pixel) on the
    same depth grid, the strides alternated call by call so that load changes hit all alike."""
    from tactile_zoo.sim.digit import DigitShader

    shaders = {stride: DigitShader(stride=stride) for stride in strides}
    times: dict[int, list[float]] = {stride: [] for stride in strides}
    for shader in shaders.values():
        shader.render(depth)
    for i in range(frames):
        for stride in strides if i % 2 else strides[::-1]:
            start = time.perf_counter()
            shaders[stride].render(depth)
            times[stride].append((time.perf_counter() - start) * 1e3)
    return {f"stride_{s}_ms": round(statistics.median(t), 3) for s, t in times.items()}


def env_speed(task: str, episodes: int, camera_hw: tuple[int, int]) -> dict[str, float]:
    from tactile_zoo.sim.env import SimStation
    from tactile_zoo.sim.experts import make_expert

    station = SimStation(task, seed=0, camera_hw=camera_hw)
    expert = make_expert(station)
    physics, render, steps = [], [], 0
    cpu_physics, cpu_render = 0.0, 0.0
    tactile = None
    for _ in range(episodes):
        obs = station.reset()
        expert.reset(obs)
        while not station.done:
            action = expert(obs)
            t0, c0 = time.perf_counter(), time.process_time()
            station.apply(action)
            t1, c1 = time.perf_counter(), time.process_time()
            obs = station.observe()
            t2, c2 = time.perf_counter(), time.process_time()
            cpu_physics += c1 - c0
            cpu_render += c2 - c1
            physics.append(t1 - t0)
            render.append(t2 - t1)
            steps += 1
            if tactile is None and min(t.normal for t in station.touch().values()) > 3.0:
                tactile = tactile_cost(station, 300)
    station.close()
    total = float(np.sum(physics) + np.sum(render))
    return {
        "task": task,
        "steps": steps,
        "camera_hw": list(camera_hw),
        "env_steps_per_s": round(steps / total, 1),
        "env_steps_per_cpu_s": round(steps / (cpu_physics + cpu_render), 1),
        "physics_ms": round(1e3 * float(np.mean(physics)), 3),
        "physics_cpu_ms": round(1e3 * cpu_physics / steps, 3),
        "observe_ms": round(1e3 * float(np.mean(render)), 3),
        "observe_cpu_ms": round(1e3 * cpu_render / steps, 3),
        "tactile": tactile or {},
    }


def parallel_observe_gain(task: str, episodes: int, camera_hw: tuple[int, int]) -> dict[str, float]:
    """``observe`` as the station runs it (the two cameras on their render threads while the
    DIGIT frames are shaded on the calling thread) against the same work one piece after the
    other, alternated step by step on the same states so that load changes hit both alike."""
    from tactile_zoo.sim.env import SimStation
    from tactile_zoo.sim.experts import make_expert

    station = SimStation(task, seed=0, camera_hw=camera_hw)
    expert = make_expert(station)
    renderers = station._renderers
    assert renderers is not None

    def serial() -> None:
        for camera in station.cameras:
            renderers.start(station.data, station._option, {camera: camera})[camera].result()
        for sensor in station.sensors:
            station.tactile_frame(sensor)

    def parallel() -> None:
        station._obs = None
        station.observe()

    times: dict[str, list[float]] = {"serial": [], "parallel": []}
    for _ in range(episodes):
        obs = station.reset()
        expert.reset(obs)
        while not station.done:
            station.apply(expert(obs))
            obs = station.observe()
            order = [("serial", serial), ("parallel", parallel)]
            for name, fn in order if len(times["serial"]) % 2 else order[::-1]:
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
    station.close()
    serial_ms = 1e3 * statistics.median(times["serial"])
    parallel_ms = 1e3 * statistics.median(times["parallel"])
    return {
        "serial_observe_ms": round(serial_ms, 3),
        "parallel_observe_ms": round(parallel_ms, 3),
        "serial_over_parallel": round(serial_ms / parallel_ms, 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--task", default="TouchSqueeze")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    from tactile_zoo.sim._gl import import_mujoco

    mujoco = import_mujoco()
    result = env_speed(args.task, args.episodes, (240, 320))
    result["observe_threads"] = parallel_observe_gain(args.task, args.episodes, (240, 320))
    result.update(
        mujoco=mujoco.__version__,
        gl=os.environ.get("MUJOCO_GL"),
        cpu=platform.processor() or platform.machine(),
        cores=os.cpu_count(),
        load_average_1min=round(os.getloadavg()[0], 2),
    )
    sys.stdout.write(json.dumps(result, indent=1) + "\n")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
