<?xml version="1.0"?>
<!-- Test robot: two revolute joints (one about a tilted axis), one prismatic joint, a fixed tip;
     mesh links referenced through package:// (obj) and a relative path (stl, scaled). -->
<robot name="three_link">
  <link name="base"/>

  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="link_1"/>
    <origin xyz="0.1 -0.05 0.2" rpy="0.1 -0.2 0.3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="10" velocity="1"/>
  </joint>

  <link name="link_1">
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="package://three_link/meshes/link_1.obj"/></geometry>
    </collision>
  </link>

  <joint name="j2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.02 0.03 0.3" rpy="1.2 0.4 -0.7"/>
    <axis xyz="0 0.6 0.8"/>
    <limit lower="-2.5" upper="2.0" effort="10" velocity="1"/>
  </joint>

  <link name="link_2">
    <collision>
      <origin xyz="0 0 0.01" rpy="0 0.5 0"/>
      <geometry><mesh filename="../meshes/link_2.stl" scale="1 2 1"/></geometry>
    </collision>
  </link>

  <joint name="j3" type="prismatic">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.25" rpy="-0.4 0 2.1"/>
    <axis xyz="1 1 0"/>
    <limit lower="-0.05" upper="0.15" effort="10" velocity="1"/>
  </joint>

  <link name="link_3">
    <collision>
      <origin xyz="0 0 0.05"/>
      <geometry><box size="0.04 0.04 0.1"/></geometry>
    </collision>
  </link>

  <joint name="tip_joint" type="fixed">
    <parent link="link_3"/>
    <child link="tip"/>
    <origin xyz="0.01 0.02 0.1" rpy="0.3 0.2 0.1"/>
  </joint>

  <link name="tip"/>
</robot>
