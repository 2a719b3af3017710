<?xml version="1.0"?>
<!-- A test hand of our own: one actuated joint ("grip") drives two fingers through URDF mimic joints.
     Finger 1 mimics it along its own chain (f1_mid, f1_tip: Pinocchio 4.1 could couple these), finger 2
     from a sibling branch (f2_base revolute, f2_slide prismatic: Pinocchio 4.1 cannot), as a gripper's do. -->
<robot name="hand">
  <link name="palm"><visual><geometry><box size="0.12 0.12 0.02"/></geometry></visual></link>
  <link name="f1a"/><link name="f1b"/><link name="f1c"/>
  <link name="f2a"/><link name="f2b"/>
  <joint name="grip" type="revolute">
    <parent link="palm"/><child link="f1a"/><origin xyz="0.06 0.03 0.01"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="1.2" effort="1" velocity="1"/>
  </joint>
  <joint name="f1_mid" type="revolute">
    <parent link="f1a"/><child link="f1b"/><origin xyz="0.05 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="1.5" effort="1" velocity="1"/><mimic joint="grip" multiplier="0.8" offset="0.1"/>
  </joint>
  <joint name="f1_tip" type="revolute">
    <parent link="f1b"/><child link="f1c"/><origin xyz="0.04 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="1.5" effort="1" velocity="1"/><mimic joint="grip" multiplier="0.5"/>
  </joint>
  <joint name="f2_base" type="revolute">
    <parent link="palm"/><child link="f2a"/><origin xyz="0.06 -0.03 0.01" rpy="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="1.5" effort="1" velocity="1"/><mimic joint="grip" multiplier="1.0"/>
  </joint>
  <joint name="f2_slide" type="prismatic">
    <parent link="f2a"/><child link="f2b"/><origin xyz="0.05 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.04" effort="1" velocity="1"/><mimic joint="grip" multiplier="0.02" offset="0.005"/>
  </joint>
</robot>
