"""UR5 DH kinematics (numpy only): FK/IK round trip, Jacobian, rotation vectors."""

import subprocess
import sys

import numpy as np

from sage_jax.sim import ur5_kinematics as kin


def test_home_pose_points_tool_down():
    T = kin.forward(kin.HOME_Q)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-3)


def test_ik_round_trip_from_nearby_start():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = kin.HOME_Q + rng.uniform(-0.4, 0.4, 6)
        T = kin.forward(q)
        q2, ok = kin.inverse(T, q + rng.uniform(-0.05, 0.05, 6))
        assert ok
        np.testing.assert_allclose(kin.forward(q2), T, atol=1e-5)


def test_jacobian_matches_finite_differences():
    q = kin.HOME_Q + 0.1
    J = kin.jacobian(q)
    eps = 1e-6
    p0 = kin.forward(q)[:3, 3]
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = eps
        np.testing.assert_allclose((kin.forward(q + dq)[:3, 3] - p0) / eps, J[:3, i], atol=1e-4)


def test_rotvec_round_trip_and_canonical_continuity():
    rng = np.random.default_rng(1)
    for _ in range(50):
        rv = rng.normal(size=3)
        rv *= rng.uniform(0.01, 3.1) / np.linalg.norm(rv)
        np.testing.assert_allclose(kin.matrix_from_rotvec(kin.rotvec_from_matrix(kin.matrix_from_rotvec(rv))),
                                   kin.matrix_from_rotvec(rv), atol=1e-8)
    # tool-down poses (angle ~ pi): a tiny tilt must not flip the stored vector's sign
    R_down = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    a = kin.canonical_rotvec(kin.matrix_from_rotvec([1e-3, 0, 0]) @ R_down)
    b = kin.canonical_rotvec(kin.matrix_from_rotvec([-1e-3, 0, 0]) @ R_down)
    assert np.linalg.norm(a - b) < 1e-2


def test_pose_round_trip():
    pose = np.array([-0.45, 0.1, 0.12, 2.2, 2.2, 0.1])
    np.testing.assert_allclose(kin.matrix_to_pose(kin.pose_to_matrix(pose)), pose, atol=1e-9)


def test_module_does_not_import_mujoco():
    code = "import sys; import sage_jax.sim.ur5_kinematics; assert 'mujoco' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
