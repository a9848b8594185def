<?xml version="1.0"?>
<!-- Two links with analytic volumes: a 10 x 8 x 6 cm box and a cylinder of radius 4 cm, length 15 cm. -->
<robot name="primitives">
  <link name="base"/>
  <joint name="yaw" type="revolute">
    <parent link="base"/>
    <child link="box_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="10" velocity="1"/>
  </joint>
  <link name="box_link">
    <collision>
      <origin xyz="0.1 0 0" rpy="0.3 0 0"/>
      <geometry><box size="0.10 0.08 0.06"/></geometry>
    </collision>
  </link>
  <joint name="pitch" type="revolute">
    <parent link="box_link"/>
    <child link="cylinder_link"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0.6 0.8"/>
    <!-- limits keep the two links apart, so that the robot's volume is the sum of theirs -->
    <limit lower="-1.0" upper="1.0" effort="10" velocity="1"/>
  </joint>
  <link name="cylinder_link">
    <collision>
      <origin xyz="0.1 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.04" length="0.15"/></geometry>
    </collision>
  </link>
</robot>
