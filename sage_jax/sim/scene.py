"""MJCF for the shared scene: table, lights, a UR5-like arm built from its DH chain, a
parallel gripper and a wrist camera. Tasks add their objects as an XML fragment.

The arm is kinematic (no actuators, no dynamics): `sage_jax.sim.robot` writes joint
angles into ``qpos`` and MuJoCo only computes poses and renders. Movable objects are
mocap bodies moved by the task logic. This keeps one control step to a few milliseconds
on a shared CPU.
"""

from __future__ import annotations

import numpy as np

from sage_jax.sim import ur5_kinematics as kin

ARM_JOINTS = tuple(f"joint{i + 1}" for i in range(6))
FINGER_JOINTS = ("finger_left", "finger_right")
CAMERA = "camera0"
MAX_GRIPPER_WIDTH = 0.085
FINGER_LENGTH = 0.055
# Wrist camera in the flange frame: off the tool axis on the flange's +y side, tilted toward
# the fingers so their tips show in the lower part of the image (UMI-style view).
CAMERA_POS = np.array([0.0, 0.08, 0.055])
CAMERA_TILT_DEG = 26.0
CAMERA_FOVY = 72.0


def _quat_x(angle: float) -> str:
    return f"{np.cos(angle / 2):.9f} {np.sin(angle / 2):.9f} 0 0"


def arm_xml() -> str:
    """Nested bodies link1..link6 (+ flange): body i turns about its z by q_i, child offset (a_i, 0, d_i), Rx(alpha_i)."""
    link_rgba = ["0.75 0.77 0.8 1", "0.3 0.45 0.65 1"]
    out = []
    for i in range(6):
        a, d = kin.A[i], kin.D[i]
        r = 0.045 if i < 3 else 0.035
        rgba = link_rgba[i % 2]
        out.append(f'<body name="link{i + 1}">')
        out.append(f'<joint name="joint{i + 1}" type="hinge" axis="0 0 1" limited="false"/>')
        out.append(f'<geom type="cylinder" size="{r} {r * 0.9:.4f}" rgba="{rgba}" group="1"/>')
        if abs(d) > 1e-9:
            out.append(f'<geom type="capsule" fromto="0 0 0 0 0 {d}" size="{r * 0.8:.4f}" rgba="{rgba}"/>')
        if abs(a) > 1e-9:
            out.append(f'<geom type="capsule" fromto="0 0 {d} {a} 0 {d}" size="{r * 0.8:.4f}" rgba="{rgba}"/>')
        out.append(f'<body name="frame{i + 1}" pos="{a} 0 {d}" quat="{_quat_x(kin.ALPHA[i])}">')
    out.append(gripper_xml())
    out.append("</body></body>" * 6)
    return "\n".join(out)


def gripper_xml() -> str:
    """Gripper and wrist camera on the flange (frame 6); the TCP is the fingertip centre."""
    tcp = kin.TCP_OFFSET
    palm_z = tcp - FINGER_LENGTH
    tilt = np.deg2rad(CAMERA_TILT_DEG)
    # camera looks along flange +z, tilted about flange x toward -y (the fingers); image up = flange +y
    cam_z = -np.array([0.0, -np.sin(tilt), np.cos(tilt)])  # camera looks along -z_cam
    cam_x = np.array([-1.0, 0.0, 0.0])
    cam_y = np.cross(cam_z, cam_x)
    xy = " ".join(f"{v:.6f}" for v in np.concatenate([cam_x, cam_y]))
    cp = " ".join(f"{v:.4f}" for v in CAMERA_POS)
    return f"""
<body name="flange">
  <geom type="cylinder" pos="0 0 0.02" size="0.035 0.02" rgba="0.15 0.15 0.17 1"/>
  <geom type="cylinder" pos="0 0 {(palm_z - 0.012 + 0.04) / 2:.4f}" size="0.02 {(palm_z - 0.012 - 0.04) / 2:.4f}" rgba="0.15 0.15 0.17 1"/>
  <geom type="box" pos="0 0 {palm_z - 0.006:.4f}" size="0.048 0.012 0.006" rgba="0.2 0.2 0.22 1"/>
  <geom type="box" pos="0 0.08 0.03" size="0.015 0.015 0.012" rgba="0.1 0.1 0.1 1"/>
  <camera name="{CAMERA}" pos="{cp}" xyaxes="{xy}" fovy="{CAMERA_FOVY}"/>
  <body name="finger_left_body" pos="0 0 {palm_z:.4f}">
    <joint name="finger_left" type="slide" axis="1 0 0" limited="false"/>
    <geom type="box" pos="0.006 0 {FINGER_LENGTH / 2:.4f}" size="0.006 0.011 {FINGER_LENGTH / 2:.4f}" rgba="0.85 0.85 0.88 1"/>
  </body>
  <body name="finger_right_body" pos="0 0 {palm_z:.4f}">
    <joint name="finger_right" type="slide" axis="-1 0 0" limited="false"/>
    <geom type="box" pos="-0.006 0 {FINGER_LENGTH / 2:.4f}" size="0.006 0.011 {FINGER_LENGTH / 2:.4f}" rgba="0.85 0.85 0.88 1"/>
  </body>
  <site name="tcp" pos="0 0 {tcp}" size="0.003"/>
</body>"""


def scene_xml(objects_xml: str, name: str) -> str:
    return f"""<mujoco model="sage_{name}">
  <compiler angle="radian"/>
  <option gravity="0 0 0"/>
  <visual>
    <quality shadowsize="0"/>
    <global offwidth="256" offheight="256"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.25 0.25 0.25" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.5 0.38" rgb2="0.58 0.47 0.36" width="64" height="64"/>
    <material name="table" texture="wood" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light name="key" pos="-0.4 -0.3 1.6" dir="0 0 -1" diffuse="0.6 0.6 0.6" directional="false" castshadow="false"/>
    <geom name="table" type="box" pos="-0.45 0 -0.02" size="0.6 0.7 0.02" material="table"/>
    <geom name="floor" type="box" pos="0 0 -0.76" size="3 3 0.01" rgba="0.3 0.3 0.32 1"/>
    <geom name="base" type="cylinder" pos="0 0 0.03" size="0.075 0.03" rgba="0.3 0.3 0.32 1"/>
    {arm_xml()}
    {objects_xml}
  </worldbody>
</mujoco>"""
