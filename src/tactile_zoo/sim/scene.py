"""The simulated station: an FR3 with a Franka Hand, a table, two DIGIT gels and two cameras.

The robot comes from franky-sim's MJCF (``franky_sim/assets/fr3.xml``, Apache-2.0), located
with :func:`importlib.util.find_spec` so franky-sim's own package (and pinocchio with it) is
never imported. :func:`build_scene` edits it with :class:`mujoco.MjSpec`:

- gravity compensation on every robot body, so the arm's position servos (kp from the MJCF)
  hold it without a Python controller;
- the hand's actuator becomes a stiff position servo on the finger tendon; its control is the
  finger opening in metres;
- each fingertip pad is replaced by a DIGIT-sized gel box carrying a ``<tactile>`` sensor on a
  taxel mesh (:func:`taxel_vertices`); the finger-mesh collisions are switched off so the
  gels alone carry the grasp;
- a table, a ``front`` camera and a ``wrist`` camera on the hand looking at the fingertips;
- shadows off; the collision meshes are drawn (``fidelity="fast"``) unless ``fidelity="full"``
  asks for the visual ones (about 5x the rendering cost, see docs/sim.md).

Task objects are added by a callback on the spec (:mod:`tactile_zoo.sim.tasks`), from
primitives, since ``<tactile>`` evaluates the touching geom's signed distance field and skips
mesh geoms.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._gl import SIM_EXTRA_HINT, import_mujoco

#: Control rate of the simulated station (Hz) and physics substeps per control step.
CONTROL_HZ = 30.0
SUBSTEPS = 17
TIMESTEP = 1.0 / (CONTROL_HZ * SUBSTEPS)

ARM_JOINTS = tuple(f"fr3_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_joint1", "finger_joint2")
#: Fingers' total opening range (m); the gripper action is this opening.
GRIPPER_MAX = 0.08
#: ``observation.gripper_closed`` is set while the gripper command is more than this below
#: fully open (m): a close has been commanded, as the real station's flag is set by a close
#: command, whatever the object's width (a threshold at half the range missed wide objects:
#: TouchSqueeze's 40-64 mm blocks are held at up to 59 mm).
GRIPPER_CLOSED_MARGIN = 0.001
#: Home configuration: hand pointing down over the table, fingers open.
HOME_Q = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785398)

FINGERS = {"left": "left_finger", "right": "right_finger"}
CAMERAS = ("front", "wrist")

#: Gel half-extents in the gel's own frame (x normal, y across the finger, z along it), m.
#: x < y < z keeps the taxel mesh's compiled frame equal to the authored one (see
#: :func:`taxel_vertices`); 15 x 20 mm is a DIGIT's sensing area, portrait.
GEL_HALF = (0.004, 0.0075, 0.010)
#: Taxel grid (across, along) = the DIGIT image's (W, H) / 10.
TAXEL_GRID = (24, 32)
# The gel centre in the finger body: where franky-sim's main pad sits, inner face at y=1.5 mm.
_GEL_POS = (0.0, 0.0055, 0.0445)
# Gel axes in the finger frame: x = finger +y (the sensing face x=-h faces the other finger),
# y = finger x (across), z = -finger z (along).
_GEL_XYAXES = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0))
# Stiff gel (direct stiffness/damping) with full friction: soft gels let every object slip.
GEL_SOLREF = (-20000.0, -300.0)
GEL_SOLIMP = (0.99, 0.99, 0.001, 0.5, 2.0)
GEL_FRICTION = (1.5, 0.005, 0.0001)
# Finger servo on the split tendon (tendon = mean finger opening): per-finger stiffness kp/4.
GRIPPER_KP = 10000.0
GRIPPER_KV = 150.0
GRIPPER_FORCE = 200.0
# Finger joint armature: keeps the stiff servo on the 15 g fingers stable at TIMESTEP.
FINGER_ARMATURE = 0.05
#: The rigid finger servo a task can ask for (:attr:`tactile_zoo.sim.task_base.Task.gripper_servo`):
#: (kp on the tendon, kv, finger armature). Per finger 250,000 N/m, so 6 N deflects a finger by
#: 0.024 mm, a quarter of :data:`WIDTH_RESOLUTION`: the Franka Hand's position mode (``move``)
#: drives its fingers through a non-backdrivable gear train, not a soft spring. The armature
#: keeps it stable at TIMESTEP (checked up to kp 2e6).
RIGID_GRIPPER_SERVO = (1.0e6, 2000.0, 0.5)
#: Resolution of the finger opening in ``observation.state`` (m). libfranka reports the width
#: as a double and Franka publishes no resolution for it; 0.1 mm is an assumption, of the order
#: of a motor encoder on a gear train and far finer than the grasp tolerance (``epsilon``,
#: default 5 mm). What matters for the tasks is that it is coarser than the servo's deflection
#: at their forces (:data:`RIGID_GRIPPER_SERVO`).
WIDTH_RESOLUTION = 1.0e-4

TABLE_HALF = (0.35, 0.45, 0.02)
TABLE_CENTRE = (0.55, 0.0)

#: ``fidelity`` values of :func:`build_scene`.
FIDELITIES = ("fast", "full")


def franky_sim_assets() -> Path:
    """Folder of franky-sim's ``fr3.xml`` and ``meshes/``, found without importing franky_sim.

    Raises:
        ImportError: franky-sim is not installed (names the ``[sim]`` extra).
    """
    spec = importlib.util.find_spec("franky_sim")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError(f"tactile_zoo.sim needs franky-sim's FR3 model: {SIM_EXTRA_HINT}")
    assets = Path(next(iter(spec.submodule_search_locations))) / "assets"
    if not (assets / "fr3.xml").is_file():
        raise FileNotFoundError(f"franky-sim is installed but {assets / 'fr3.xml'} is missing")
    return assets


def taxel_vertices(
    half: tuple[float, float, float] = GEL_HALF, grid: tuple[int, int] = TAXEL_GRID
) -> np.ndarray:
    """Taxel mesh of a gel: a ``grid = (ny, nz)`` lattice on the sensing face ``x = -half[0]``
    plus the four corners of the back face, ``(ny * nz + 4, 3)`` float64.

    MuJoCo moves every mesh to its inertial frame while ``<tactile>`` reads the compiled
    vertices as gel-frame points. This mesh's convex hull is the box ``[-hx, hx] x [-hy, hy] x
    [-hz, hz]``, centred with principal axes along x, y, z in that order (``hx < hy < hz``), so
    its inertial frame is the identity: the compiled ``mesh_pos`` is 0 and ``mesh_quat`` is
    ``(1, 0, 0, 0)`` (the centred-box rule, checked in tests/sim). Row ``j * ny + i`` is the
    taxel at across-index ``i`` and along-index ``j``.
    """
    hx, hy, hz = half
    if not hx < hy < hz:
        raise ValueError(f"taxel_vertices: half-extents must satisfy x < y < z, got {half}")
    ny, nz = grid
    if ny < 2 or nz < 2:
        raise ValueError(f"taxel_vertices: grid needs >= 2 taxels per side, got {grid}")
    ys, zs = np.linspace(-hy, hy, ny), np.linspace(-hz, hz, nz)
    zz, yy = np.meshgrid(zs, ys, indexing="ij")
    face = np.stack([np.full(yy.size, -hx), yy.ravel(), zz.ravel()], axis=1)
    back = np.array([[hx, sy * hy, sz * hz] for sy in (-1, 1) for sz in (-1, 1)])
    return np.concatenate([face, back])


def look_at_quat(pos: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a MuJoCo camera at ``pos`` looking at ``target`` with the
    image's up towards ``up`` (a camera looks along its -z, x to the right, y up)."""
    mujoco = import_mujoco()
    z = np.asarray(pos, float) - np.asarray(target, float)
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([x, y, z], axis=1).ravel())
    return quat


@dataclass
class Scene:
    """A compiled scene and the indices the station needs.

    Attributes:
        model: The compiled ``mujoco.MjModel``.
        fidelity: ``"fast"`` (collision meshes drawn) or ``"full"`` (visual meshes).
        arm_qpos: qpos addresses of the 7 arm joints.
        arm_dof: dof addresses of the 7 arm joints.
        finger_qpos: qpos addresses of the two finger joints.
        arm_actuators: actuator ids of the 7 arm servos; ``gripper_actuator`` the hand's.
        gripper_actuator: Actuator id of the finger servo (control = opening / 2, m).
        gels: Sensor name -> gel geom id.
        gel_bodies: Sensor name -> finger body id.
        tactile_adr: Sensor name -> (sensordata address, taxel count).
        tcp_site: Site id between the fingertips (the tool centre point).
        hand_body: Body id of the hand.
    """

    model: Any
    fidelity: str
    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    finger_qpos: np.ndarray
    arm_actuators: np.ndarray
    gripper_actuator: int
    gels: dict[str, int]
    gel_bodies: dict[str, int]
    tactile_adr: dict[str, tuple[int, int]]
    tcp_site: int
    hand_body: int


def _robot_spec(mujoco: Any) -> Any:
    assets = franky_sim_assets()
    spec = mujoco.MjSpec.from_file(str(assets / "fr3.xml"))
    # fr3.xml says meshdir="assets", which is wrong for the installed (wheel) layout.
    spec.meshdir = str(assets / "meshes")
    return spec


def _drop_visual_meshes(spec: Any) -> None:
    # The visual OBJs are 57 MB; not loading them makes compiling ~5x faster.
    for geom in list(spec.geoms):
        if geom.group == 2 and geom.meshname:
            spec.delete(geom)
    used = {g.meshname for g in spec.geoms}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)


def _edit_robot(mujoco: Any, spec: Any) -> None:
    for body in spec.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    hand = spec.actuator("hand")
    hand.inheritrange = 0.0
    hand.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    hand.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    hand.gainprm[0] = GRIPPER_KP
    hand.biasprm[:3] = [0.0, -GRIPPER_KP, -GRIPPER_KV]
    hand.ctrlrange = [0.0, GRIPPER_MAX / 2]
    hand.forcerange = [-GRIPPER_FORCE, GRIPPER_FORCE]
    for name in FINGER_JOINTS:
        spec.joint(name).armature = FINGER_ARMATURE
    vertices = taxel_vertices()
    for sensor, finger in FINGERS.items():
        body = spec.body(finger)
        for geom in list(body.geoms):
            is_collision = geom.contype != 0 or geom.conaffinity != 0
            if is_collision and geom.type == mujoco.mjtGeom.mjGEOM_BOX:
                spec.delete(geom)  # franky-sim's fingertip pads: the gel replaces them
            elif is_collision:
                # The finger's collision mesh: off, so it cannot carry a load the gel misses.
                geom.contype, geom.conaffinity = 0, 0
        gel = body.add_geom(
            name=f"gel_{sensor}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(GEL_HALF),
            pos=list(_GEL_POS),
            rgba=[0.75, 0.75, 0.8, 1.0],
            friction=list(GEL_FRICTION),
            solref=list(GEL_SOLREF),
            solimp=list(GEL_SOLIMP),
            group=0,
            mass=0.0,
            density=0.0,
        )
        gel.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
        gel.alt.xyaxes = [*_GEL_XYAXES[0], *_GEL_XYAXES[1]]
        spec.add_mesh(name=f"taxels_{sensor}", uservert=vertices.ravel().tolist())
        spec.add_sensor(
            name=f"tactile_{sensor}",
            type=mujoco.mjtSensor.mjSENS_TACTILE,
            objtype=mujoco.mjtObj.mjOBJ_MESH,
            objname=f"taxels_{sensor}",
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=f"gel_{sensor}",
        )
    hand_body = spec.body("hand")
    tcp = (0.0, 0.0, 0.0584 + _GEL_POS[2])
    hand_body.add_site(name="tcp", pos=list(tcp), size=[0.002, 0, 0], group=4)
    # The wrist camera sits off the closing axis (hand x) and tilts at the fingertips.
    cam_pos = np.array([0.09, 0.0, 0.02])
    hand_body.add_camera(
        name="wrist",
        pos=cam_pos.tolist(),
        quat=look_at_quat(cam_pos, np.array(tcp) + [0, 0, 0.01], np.array([0.0, 0.0, -1.0])),
        fovy=75.0,
    )


def _add_world(mujoco: Any, spec: Any) -> None:
    spec.option.timestep = TIMESTEP
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640
    world = spec.worldbody
    world.add_light(pos=[0.5, 0.0, 1.5], dir=[0, 0, -1], castshadow=False, diffuse=[0.7] * 3)
    # A flat box, not a plane: MuJoCo draws a plane as a grid of quads, which cost llvmpipe
    # ~1.3 ms per 240x320 frame (a box is 12 triangles).
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[2, 2, 0.01],
        pos=[0, 0, -0.76],
        rgba=[0.35, 0.37, 0.4, 1],
    )
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(TABLE_HALF),
        pos=[TABLE_CENTRE[0], TABLE_CENTRE[1], -TABLE_HALF[2]],
        rgba=[0.55, 0.42, 0.3, 1],
        friction=[1.0, 0.005, 0.0001],
    )
    front = np.array([1.35, 0.0, 0.45])
    world.add_camera(
        name="front",
        pos=front.tolist(),
        quat=look_at_quat(front, np.array([0.45, 0.0, 0.08]), np.array([0.0, 0.0, 1.0])),
        fovy=50.0,
    )


def build_scene(
    add_objects: Callable[[Any], None] | None = None, *, fidelity: str = "fast"
) -> Scene:
    """Build and compile the scene.

    Args:
        add_objects: Called with the :class:`mujoco.MjSpec` before compiling, to add task
            objects (primitives only: ``<tactile>`` skips mesh geoms).
        fidelity: ``"fast"`` draws the robot's collision meshes (3k faces), ``"full"`` its
            visual meshes (240k faces).

    Returns:
        The compiled :class:`Scene`.
    """
    if fidelity not in FIDELITIES:
        raise ValueError(f"build_scene: fidelity must be one of {FIDELITIES}, got {fidelity!r}")
    mujoco = import_mujoco()
    spec = _robot_spec(mujoco)
    if fidelity == "fast":
        _drop_visual_meshes(spec)
    _edit_robot(mujoco, spec)
    _add_world(mujoco, spec)
    if add_objects is not None:
        add_objects(spec)
    model = spec.compile()
    return _index(mujoco, model, fidelity)


def _index(mujoco: Any, model: Any, fidelity: str) -> Scene:
    def jid(name: str) -> int:
        return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name))

    arm = [jid(n) for n in ARM_JOINTS]
    tactile = {}
    for sensor in FINGERS:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"tactile_{sensor}")
        tactile[sensor] = (int(model.sensor_adr[sid]), int(model.sensor_dim[sid]) // 3)
    gels = {s: int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"gel_{s}")) for s in FINGERS}
    return Scene(
        model=model,
        fidelity=fidelity,
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm]),
        arm_dof=np.array([model.jnt_dofadr[j] for j in arm]),
        finger_qpos=np.array([model.jnt_qposadr[jid(n)] for n in FINGER_JOINTS]),
        arm_actuators=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ARM_JOINTS]
        ),
        gripper_actuator=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "hand")),
        gels=gels,
        gel_bodies={s: int(model.geom_bodyid[g]) for s, g in gels.items()},
        tactile_adr=tactile,
        tcp_site=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")),
        hand_body=int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")),
    )


def set_gripper_servo(scene: Scene, kp: float, kv: float, armature: float) -> None:
    """Give the compiled model's finger servo the gains ``kp``, ``kv`` (on the tendon) and the
    finger joints the ``armature`` (what :func:`build_scene` sets from the module constants)."""
    model, act = scene.model, scene.gripper_actuator
    if not (kp > 0 and kv >= 0 and armature > 0):
        raise ValueError(
            f"set_gripper_servo: expected kp > 0, kv >= 0, armature > 0, got {kp}, {kv}, {armature}"
        )
    model.actuator_gainprm[act, 0] = kp
    model.actuator_biasprm[act, :3] = [0.0, -kp, -kv]
    joints = [int(np.nonzero(model.jnt_qposadr == a)[0][0]) for a in scene.finger_qpos]
    model.dof_armature[model.jnt_dofadr[joints]] = armature


def set_arm_servo(scene: Scene, scale: float) -> None:
    """Stiffen the compiled model's arm position servos by ``scale``: kp times ``scale``, kv
    times its square root (the damping ratio kept)."""
    if not scale > 0:
        raise ValueError(f"set_arm_servo: expected scale > 0, got {scale}")
    model, acts = scene.model, scene.arm_actuators
    model.actuator_gainprm[acts, 0] *= scale
    model.actuator_biasprm[acts, 1] *= scale
    model.actuator_biasprm[acts, 2] *= np.sqrt(scale)


def scene_option(scene: Scene) -> Any:
    """``mujoco.MjvOption`` drawing the meshes ``scene.fidelity`` asks for (group 2 visual,
    group 3 collision; groups 0-1 are the gels, table and task objects)."""
    mujoco = import_mujoco()
    option = mujoco.MjvOption()
    full = scene.fidelity == "full"
    option.geomgroup[2] = int(full)
    option.geomgroup[3] = int(not full)
    return option
