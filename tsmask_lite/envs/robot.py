"""The robot: a Cartesian gantry with a suction-cup end effector and a ``wrist`` camera.

Three slide joints (x, y, z) under position control, with gravity compensation, carry a square
suction pad. A MuJoCo adhesion actuator pulls on whatever the pad touches while the gripper command
is on: a grasp only needs the pad to land on top of a cube, a tolerance of about +-2 cm, far wider
than what a 64 x 64 camera resolves (docs/design.md, sections 4.1 and 5). The task turns actions
(end-effector deltas plus a gripper command) into joint targets; see ``tasks.py``.
"""

from __future__ import annotations

from dm_control import mjcf

from tsmask_lite.envs.props import MJCFEntity

HOME = (0.0, 0.0, 0.20)                 # end-effector position at the start of an episode (pad bottom)
WORKSPACE_LOW = (-0.28, -0.28, 0.0)
WORKSPACE_HIGH = (0.28, 0.28, 0.30)
PAD_HALF = 0.018

_XML = f"""
<mujoco model="gantry">
  <default>
    <joint type="slide" damping="40" armature="0.1"/>
    <position kp="1500" forcerange="-80 80"/>
  </default>
  <worldbody>
    <body name="carriage" gravcomp="1">
      <joint name="x" axis="1 0 0" range="{WORKSPACE_LOW[0]} {WORKSPACE_HIGH[0]}"/>
      <joint name="y" axis="0 1 0" range="{WORKSPACE_LOW[1]} {WORKSPACE_HIGH[1]}"/>
      <joint name="z" axis="0 0 1" range="{WORKSPACE_LOW[2]} {WORKSPACE_HIGH[2]}"/>
      <geom name="column" type="cylinder" size="0.006 0.06" pos="0 0 0.075" rgba="0.55 0.55 0.6 1"
            contype="0" conaffinity="0" mass="0.5"/>
      <body name="hand" gravcomp="1">
        <geom name="pad" type="box" size="{PAD_HALF} {PAD_HALF} 0.006" pos="0 0 0.006" rgba="0.15 0.15 0.15 1"
              mass="0.2" friction="1.5 0.01 0.001"/>
        <site name="tcp" pos="0 0 0" size="0.004" rgba="1 1 1 0"/>
        <camera name="wrist" pos="0 -0.07 0.10" xyaxes="1 0 0 0 0.89 0.45" fovy="75"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="x" joint="x" ctrlrange="{WORKSPACE_LOW[0]} {WORKSPACE_HIGH[0]}"/>
    <position name="y" joint="y" ctrlrange="{WORKSPACE_LOW[1]} {WORKSPACE_HIGH[1]}"/>
    <position name="z" joint="z" ctrlrange="{WORKSPACE_LOW[2]} {WORKSPACE_HIGH[2]}"/>
    <adhesion name="suction" body="hand" ctrlrange="0 1" gain="25"/>
  </actuator>
</mujoco>
"""


class GantryGripper(MJCFEntity):
    """The gantry robot as a composer entity; joints and actuators are ``x``, ``y``, ``z``, ``suction``."""

    def _build(self) -> None:
        self._mjcf_root = mjcf.from_xml_string(_XML)
        self.joints = [self._mjcf_root.find("joint", n) for n in ("x", "y", "z")]
        self.actuators = [self._mjcf_root.find("actuator", n) for n in ("x", "y", "z", "suction")]
        self.tcp = self._mjcf_root.find("site", "tcp")
        self.wrist_camera = self._mjcf_root.find("camera", "wrist")
        self.pad = self._mjcf_root.find("geom", "pad")
