"""MuJoCo import with a headless OpenGL backend chosen first.

MuJoCo's Python bindings read ``MUJOCO_GL`` once, when ``mujoco`` is imported, so the backend
must be set before that import. :func:`import_mujoco` keeps a user's ``MUJOCO_GL`` and otherwise
picks ``egl`` (Mesa's EGL renders on the CPU through llvmpipe without a display) or, when no
libEGL is installed, ``osmesa``. :func:`check_rendering` turns a backend that fails into an
error naming the Debian packages that provide it.
"""

from __future__ import annotations

import ctypes.util
import importlib
import importlib.util
import os
import sys
from types import ModuleType

#: Backend -> shared library it needs, and the Debian packages that provide it.
GL_BACKENDS: dict[str, tuple[str, str]] = {
    "egl": ("EGL", "libegl1 libegl-mesa0 libgl1-mesa-dri"),
    "osmesa": ("OSMesa", "libosmesa6"),
}

SIM_EXTRA_HINT = "pip install 'tactile-zoo[sim]'"


def choose_gl_backend() -> str:
    """The backend to use: ``$MUJOCO_GL`` if set, else ``egl`` if libEGL is found, else
    ``osmesa`` if libOSMesa is found, else ``egl`` (rendering then fails with a clear error)."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen.lower()
    for backend, (lib, _) in GL_BACKENDS.items():
        if ctypes.util.find_library(lib):
            return backend
    return "egl"


def select_gl_backend() -> None:
    """Set ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) unless mujoco is already imported (then it
    is too late; :func:`check_rendering` says so if rendering fails). Importing
    :mod:`tactile_zoo.sim` calls this."""
    if "mujoco" in sys.modules:
        return
    backend = choose_gl_backend()
    os.environ["MUJOCO_GL"] = backend
    if backend in GL_BACKENDS:
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)


def import_mujoco() -> ModuleType:
    """``mujoco``, imported after ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) are set.

    Raises:
        ImportError: mujoco is not installed (names the ``[sim]`` extra).
    """
    select_gl_backend()
    try:
        import mujoco
    except ImportError as err:
        raise ImportError(f"tactile_zoo.sim needs mujoco: {SIM_EXTRA_HINT}") from err
    return mujoco


def preload_llvm_users() -> None:
    """Load triton's native library (if triton is installed) before the first GL context.

    Mesa's llvmpipe (under both EGL and OSMesa) loads its own LLVM; triton's ``libtriton.so``
    bundles another, and loading it *after* Mesa's crashes the process (a segfault on
    ``import torchvision.ops``, which imports triton through ``torch._dynamo``). Loaded first,
    the two coexist. Costs about 0.5 s once, only where triton is installed.
    """
    if "triton._C.libtriton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    importlib.import_module("triton._C.libtriton")


def check_rendering(model: object) -> None:
    """Create and release a 1x1 offscreen renderer on ``model``; raise a clear error if the
    backend cannot render. Calls :func:`preload_llvm_users` first.

    Raises:
        RuntimeError: naming the backend tried and the packages to install.
    """
    mujoco = import_mujoco()
    preload_llvm_users()
    backend = os.environ.get("MUJOCO_GL", "?")
    try:
        renderer = mujoco.Renderer(model, 1, 1)
    except Exception as err:  # mujoco raises FatalError, PyOpenGL NullFunctionError, ...
        hints = "; ".join(f"MUJOCO_GL={b} needs Debian {p}" for b, (_, p) in GL_BACKENDS.items())
        raise RuntimeError(
            f"offscreen rendering with MUJOCO_GL={backend} failed ({type(err).__name__}: {err}). "
            f"{hints}. MUJOCO_GL is read when mujoco is imported: import tactile_zoo.sim (or set "
            "MUJOCO_GL) before mujoco, or construct the simulator with "
            "cameras=() and tactile images off to run without rendering."
        ) from err
    renderer.close()
