from __future__ import annotations

import numpy as np
import pytest

from tactile_zoo.sim.scene import GEL_HALF, TAXEL_GRID, build_scene, taxel_vertices


@pytest.fixture(scope="module")
def scene():
    return build_scene()


def test_taxel_mesh_compiles_to_the_authored_frame(scene) -> None:
    # <tactile> reads the compiled vertices as gel-frame points: a mesh MuJoCo moved or rotated
    # to its inertial frame would put every taxel in the wrong place.
    model = scene.model
    import mujoco

    for sensor in ("left", "right"):
        mid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MESH, f"taxels_{sensor}")
        np.testing.assert_array_equal(model.mesh_pos[mid], 0.0)
        np.testing.assert_allclose(model.mesh_quat[mid], [1, 0, 0, 0], atol=1e-12)
        adr, n = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
        np.testing.assert_allclose(model.mesh_vert[adr : adr + n], taxel_vertices(), atol=1e-6)
        assert scene.tactile_adr[sensor][1] == TAXEL_GRID[0] * TAXEL_GRID[1] + 4


def test_taxel_rule_rejects_unordered_extents() -> None:
    with pytest.raises(ValueError, match="x < y < z"):
        taxel_vertices((0.01, 0.005, 0.02))


def test_gel_face_reads_a_pressed_sphere_where_it_is(scene) -> None:
    import mujoco

    def add(spec):
        body = spec.worldbody.add_body(name="ball", mocap=True)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.004, 0, 0])

    sc = build_scene(add)
    m = sc.model
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    gel = sc.gels["left"]
    rot, centre = d.geom_xmat[gel].reshape(3, 3), d.geom_xpos[gel]
    # 0.5 mm into the sensing face (x = -h), at across 3 mm, along 5 mm.
    local = np.array([-GEL_HALF[0] - 0.004 + 0.0005, 0.003, 0.005])
    d.mocap_pos[0] = centre + rot @ local
    mujoco.mj_forward(m, d)
    adr, _ = sc.tactile_adr["left"]
    ny, nz = TAXEL_GRID
    depth = d.sensordata[adr : adr + ny * nz].reshape(nz, ny)
    row, col = np.unravel_index(depth.argmax(), depth.shape)
    assert depth.max() == pytest.approx(0.0005, rel=0.05)
    assert row == round((0.005 + GEL_HALF[2]) / (2 * GEL_HALF[2]) * (nz - 1))
    assert col == round((0.003 + GEL_HALF[1]) / (2 * GEL_HALF[1]) * (ny - 1))
