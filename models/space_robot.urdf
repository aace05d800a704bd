<?xml version="1.0"?>
<!-- 13-DOF free-floating space robot of Table 1 (H-infinity sliding-mode paper).
     Standard DH T_{i-1,i} = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i); the frame of link i is DH frame i-1
     rotated by q_i about z (origin at joint i). Centre of mass of link i at (a_i/2, 0, d_i/2) in its frame,
     principal axes along the link frame (links 3-4: diag(0.03, 2.76, 2.76)). Joint 1 on a massless boom at
     (4.0, -0.5, 0.25) m in the base frame. End effector "ee" = DH frame 7. Same model as
     MultibodyModel::space_robot (src/model/multibody/space_robot.rs). -->
<robot name="space_robot">
  <link name="base">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2811.0"/>
      <inertia ixx="473.0" ixy="0" ixz="0" iyy="473.0" iyz="0" izz="467.0"/>
    </inertial>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0.0 0 0.0" rpy="0 0 0"/>
      <mass value="2.8"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="4.0 -0.5 0.25" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.0 0 0.05" rpy="0 0 0"/>
      <mass value="2.8"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.0 0 0.0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.5 0 0.0" rpy="0 0 0"/>
      <mass value="25.39"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="2.76" iyz="0" izz="2.76"/>
    </inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.0 0 0.1" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0.5 0 0.0" rpy="0 0 0"/>
      <mass value="25.39"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="2.76" iyz="0" izz="2.76"/>
    </inertial>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="1.0 0 0.0" rpy="0.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="link5">
    <inertial>
      <origin xyz="0.0 0 0.15" rpy="0 0 0"/>
      <mass value="2.8"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="1.0 0 0.0" rpy="0.0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0.0 0 0.05" rpy="0 0 0"/>
      <mass value="2.8"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0.0 0 0.3" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="link7">
    <inertial>
      <origin xyz="0.0 0 0.0" rpy="0 0 0"/>
      <mass value="10.6"/>
      <inertia ixx="1.33" ixy="0" ixz="0" iyy="1.0" iyz="0" izz="1.5"/>
    </inertial>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/>
    <child link="link7"/>
    <origin xyz="0.0 0 0.1" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="1000" velocity="10"/>
  </joint>
  <link name="ee"/>
  <joint name="ee_joint" type="fixed">
    <parent link="link7"/>
    <child link="ee"/>
    <origin xyz="0.0 0 0.0" rpy="0.0 0 0"/>
  </joint>
</robot>
