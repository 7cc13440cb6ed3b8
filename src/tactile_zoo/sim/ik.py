"""Damped least-squares inverse kinematics of the tool centre point, for the scripted experts."""

from __future__ import annotations

import numpy as np

from ._gl import import_mujoco
from .scene import Scene

#: The TCP orientation of every scripted motion: fingers down, closing along world y.
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


class TcpIK:
    """Joint targets putting the TCP site at a position with a fixed orientation.

    Works on its own scratch ``MjData``, so solving never disturbs the simulation.
    """

    def __init__(self, scene: Scene, *, damping: float = 1e-3, iterations: int = 20) -> None:
        self._mj = import_mujoco()
        self.scene = scene
        self.data = self._mj.MjData(scene.model)
        self.damping = damping
        self.iterations = iterations
        nv = scene.model.nv
        self._jp = np.zeros((3, nv))
        self._jr = np.zeros((3, nv))
        model = scene.model
        joints = [int(model.dof_jntid[d]) for d in scene.arm_dof]
        self._low = model.jnt_range[joints, 0]
        self._high = model.jnt_range[joints, 1]

    def solve(self, q_init: np.ndarray, pos: np.ndarray, rot: np.ndarray = DOWN) -> np.ndarray:
        """``(7,)`` joint positions for TCP position ``pos`` (3,) and rotation ``rot`` (3, 3),
        starting from ``q_init`` (7,); the best found if it does not converge."""
        mj, scene, data = self._mj, self.scene, self.data
        q = np.array(q_init, dtype=float)
        cols = scene.arm_dof
        for _ in range(self.iterations):
            data.qpos[scene.arm_qpos] = q
            mj.mj_kinematics(scene.model, data)
            mj.mj_comPos(scene.model, data)
            x = data.site_xpos[scene.tcp_site]
            r = data.site_xmat[scene.tcp_site].reshape(3, 3)
            err_p = np.asarray(pos) - x
            err_r = 0.5 * sum(np.cross(r[:, i], rot[:, i]) for i in range(3))
            err = np.concatenate([err_p, err_r])
            if np.abs(err_p).max() < 1e-4 and np.abs(err_r).max() < 1e-3:
                break
            mj.mj_jacSite(scene.model, data, self._jp, self._jr, scene.tcp_site)
            jac = np.concatenate([self._jp[:, cols], self._jr[:, cols]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self.damping * np.eye(6), err)
            q = np.clip(q + dq, self._low, self._high)
        return q
