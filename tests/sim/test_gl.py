from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tactile_zoo.sim._gl import choose_gl_backend

SRC = Path(__file__).resolve().parents[2] / "src"


def test_user_choice_of_backend_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "OSMesa")
    assert choose_gl_backend() == "osmesa"


@pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton not installed")
def test_rendering_then_loading_triton_does_not_crash() -> None:
    # Mesa's LLVM first, triton's bundled LLVM second used to segfault (torchvision.ops
    # imports triton); the station preloads triton before its first GL context.
    code = (
        "from tactile_zoo.sim.env import SimStation\n"
        "st = SimStation('PressHold', cameras=('wrist',), camera_hw=(8, 8), tactile=False)\n"
        "st.reset(); st.close()\n"
        "import triton._C.libtriton\n"
        "print('ok')\n"
    )
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
