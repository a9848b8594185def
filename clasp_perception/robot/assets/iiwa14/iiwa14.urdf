<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820 kinematics with a simple parallel-jaw gripper, for clasp-perception.
  Collision geometry only (primitives); see README.md in this folder for the sources and frames.
  Angles in radians: 1.5707963267948966 = 90 deg, 3.141592653589793 = 180 deg,
  limits 170 deg = 2.9670597283903604, 120 deg = 2.0943951023931953, 175 deg = 3.0543261909900763.
-->
<robot name="iiwa14">

  <!-- ================= arm ================= -->

  <link name="iiwa_link_0">
    <!-- base housing, up to the height of joint 1 -->
    <collision>
      <origin xyz="0 0 0.07875"/>
      <geometry><cylinder radius="0.1" length="0.1575"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="320" velocity="1.4835"/>
  </joint>

  <link name="iiwa_link_1">
    <!-- shaft along z up to joint 2, and the joint-2 housing -->
    <collision>
      <origin xyz="0 0 0.10125"/>
      <geometry><cylinder radius="0.075" length="0.2025"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.2025"/>
      <geometry><sphere radius="0.075"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <origin xyz="0 0 0.2025" rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="320" velocity="1.4835"/>
  </joint>

  <link name="iiwa_link_2">
    <!-- shaft along y up to joint 3, and the joint-3 housing -->
    <collision>
      <origin xyz="0 0.10225 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.075" length="0.2045"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.2045 0"/>
      <geometry><sphere radius="0.075"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <origin xyz="0 0.2045 0" rpy="1.5707963267948966 0 3.141592653589793"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="176" velocity="1.7453"/>
  </joint>

  <link name="iiwa_link_3">
    <collision>
      <origin xyz="0 0 0.10775"/>
      <geometry><cylinder radius="0.07" length="0.2155"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.2155"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2155" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="176" velocity="1.3090"/>
  </joint>

  <link name="iiwa_link_4">
    <collision>
      <origin xyz="0 0.09225 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.07" length="0.1845"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.1845 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <origin xyz="0 0.1845 0" rpy="-1.5707963267948966 3.141592653589793 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="110" velocity="2.2689"/>
  </joint>

  <link name="iiwa_link_5">
    <collision>
      <origin xyz="0 0 0.10775"/>
      <geometry><cylinder radius="0.065" length="0.2155"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.2155"/>
      <geometry><sphere radius="0.065"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2155" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="40" velocity="2.3562"/>
  </joint>

  <link name="iiwa_link_6">
    <collision>
      <origin xyz="0 0.0405 0" rpy="-1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.065" length="0.081"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.081 0"/>
      <geometry><sphere radius="0.065"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <origin xyz="0 0.081 0" rpy="-1.5707963267948966 3.141592653589793 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543261909900763" upper="3.0543261909900763" effort="40" velocity="2.3562"/>
  </joint>

  <link name="iiwa_link_7">
    <!-- flange disc -->
    <collision>
      <origin xyz="0 0 0.0225"/>
      <geometry><cylinder radius="0.05" length="0.045"/></geometry>
    </collision>
  </link>

  <joint name="iiwa_joint_flange" type="fixed">
    <parent link="iiwa_link_7"/>
    <child link="iiwa_flange"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>

  <!-- tool mounting face: z out of the arm -->
  <link name="iiwa_flange"/>

  <!-- ================= gripper ================= -->

  <joint name="gripper_mount" type="fixed">
    <parent link="iiwa_flange"/>
    <child link="gripper_palm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>

  <link name="gripper_palm">
    <collision>
      <origin xyz="0 0 0.02"/>
      <geometry><box size="0.06 0.14 0.04"/></geometry>
    </collision>
  </link>

  <!-- fingers fixed half open: 0.078 m between their inner faces -->
  <joint name="gripper_left_finger_joint" type="fixed">
    <parent link="gripper_palm"/>
    <child link="gripper_left_finger"/>
    <origin xyz="0 0.045 0.04" rpy="0 0 0"/>
  </joint>

  <link name="gripper_left_finger">
    <collision>
      <origin xyz="0 0 0.04"/>
      <geometry><box size="0.02 0.012 0.08"/></geometry>
    </collision>
  </link>

  <joint name="gripper_right_finger_joint" type="fixed">
    <parent link="gripper_palm"/>
    <child link="gripper_right_finger"/>
    <origin xyz="0 -0.045 0.04" rpy="0 0 0"/>
  </joint>

  <link name="gripper_right_finger">
    <collision>
      <origin xyz="0 0 0.04"/>
      <geometry><box size="0.02 0.012 0.08"/></geometry>
    </collision>
  </link>

  <!-- tool centre point at the height of the fingertips, between the fingers -->
  <joint name="gripper_tip_joint" type="fixed">
    <parent link="gripper_palm"/>
    <child link="gripper_tip"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
  </joint>

  <link name="gripper_tip"/>

</robot>
