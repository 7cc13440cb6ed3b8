"""A CPU simulation of the study's station: FR3 + Franka Hand, two DIGITs, two cameras (MuJoCo).

Install with ``pip install 'tactile-zoo[sim]'``. Nothing here is imported by ``import
tactile_zoo``; import the submodules (:mod:`.env` for :class:`~.env.SimStation`, :mod:`.tasks`,
:mod:`.experts`, :mod:`.scene`, :mod:`.digit`, :mod:`.gym` for the gymnasium environments,
:mod:`.cli` for ``tactile-zoo sim``). docs/sim.md is the guide.
"""

from ._gl import select_gl_backend

# MuJoCo reads MUJOCO_GL when it is imported: choose the headless backend first.
select_gl_backend()
