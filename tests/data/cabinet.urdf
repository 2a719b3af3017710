<?xml version="1.0"?>
<!-- A test object of our own: a cabinet with a hinged door (revolute), a knob on the door (continuous)
     and a slide whose axis is not a frame axis (prismatic, unaligned). -->
<robot name="cabinet">
  <link name="body"/>
  <link name="door"/>
  <link name="knob"/>
  <link name="slide"/>
  <joint name="hinge" type="revolute">
    <parent link="body"/>
    <child link="door"/>
    <origin xyz="0.2 -0.15 0.0" rpy="0 0 0.3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" effort="0" velocity="1"/>
  </joint>
  <joint name="knob_turn" type="continuous">
    <parent link="door"/>
    <child link="knob"/>
    <origin xyz="0.02 0.25 0.1" rpy="0 1.5707963 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="tray" type="prismatic">
    <parent link="body"/>
    <child link="slide"/>
    <origin xyz="0.1 0.1 -0.2" rpy="0.1 0 0"/>
    <axis xyz="0.6 0.8 0"/>
    <limit lower="0" upper="0.3" effort="0" velocity="1"/>
  </joint>
</robot>
