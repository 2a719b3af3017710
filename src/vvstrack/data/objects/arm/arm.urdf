<?xml version="1.0"?>
<!-- A four-joint arm of boxes for vvstrack's robot demo scene (written for vvstrack; same licence).
     Base frame: x towards the camera, y to the left, z up; the turret yaws about z, the shoulder,
     elbow and wrist pitch about y. Boxes only, so the model's own geometry (visibility, occlusion)
     and MuJoCo's rendering agree exactly. -->
<robot name="arm">
  <link name="base">
    <inertial><origin xyz="0 0 0.1"/><mass value="10.0"/><inertia ixx="0.19467" iyy="0.10833" izz="0.23633" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.10"/><geometry><box size="0.30 0.44 0.20"/></geometry></visual>
  </link>
  <link name="turret">
    <inertial><origin xyz="0 0 0.06"/><mass value="2.0"/><inertia ixx="0.0078" iyy="0.0078" izz="0.0108" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.06"/><geometry><box size="0.18 0.18 0.12"/></geometry></visual>
  </link>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 0.19"/><mass value="1.5"/><inertia ixx="0.0193" iyy="0.0193" izz="0.0025" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.19"/><geometry><box size="0.10 0.10 0.38"/></geometry></visual>
  </link>
  <link name="forearm">
    <inertial><origin xyz="0 0 0.16"/><mass value="1.0"/><inertia ixx="0.0093667" iyy="0.0093667" izz="0.0016667" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.16"/><geometry><box size="0.10 0.10 0.32"/></geometry></visual>
  </link>
  <link name="hand">
    <inertial><origin xyz="0 0 0.05"/><mass value="0.5"/><inertia ixx="0.0010167" iyy="0.0010167" izz="0.0012" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.05"/><geometry><box size="0.12 0.12 0.10"/></geometry></visual>
  </link>
  <joint name="yaw" type="revolute">
    <parent link="base"/><child link="turret"/><origin xyz="0 0 0.20"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="10" velocity="2"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="turret"/><child link="upper_arm"/><origin xyz="0 0 0.12"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="10" velocity="2"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/><origin xyz="0 0 0.38"/><axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="2.2" effort="10" velocity="2"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="forearm"/><child link="hand"/><origin xyz="0 0 0.32"/><axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="10" velocity="2"/>
  </joint>
</robot>
