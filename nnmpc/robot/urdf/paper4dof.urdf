<?xml version="1.0"?>
<!-- Toshani & Farrokhi (2014) 4-DoF redundant arm, Table I. World origin at the shoulder;
     link 1 is a vertical column from (0, 0, -l1) to the origin. Links 2-4 are uniform thin rods
     along their local x axis (inertia m l^2/12 about the transverse axes, none about the rod axis);
     link 1 spins about its own axis and is a solid cylinder of radius 0.05 m. -->
<robot name="paper4dof">
  <link name="world"/>
  <link name="base"/>
  <joint name="base_mount" type="fixed">
    <parent link="world"/>
    <child link="base"/>
    <origin xyz="0 0 -1.0" rpy="0 0 0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.083958333333333343" ixy="0" ixz="0" iyy="0.083958333333333343" iyz="0" izz="0.0012500000000000002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.5" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="1"/></geometry>
    </visual>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="184" velocity="6.981317007977318"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0.010416666666666666" iyz="0" izz="0.010416666666666666"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.5"/></geometry>
    </visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 1" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="184" velocity="6.981317007977318"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.20000000000000001 0 0" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0.0053333333333333349" iyz="0" izz="0.0053333333333333349"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.4"/></geometry>
    </visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="18.4" velocity="6.981317007977318"/>
  </joint>
  <link name="link4">
    <inertial>
      <origin xyz="0.14999999999999999 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0.0022499999999999998" iyz="0" izz="0.0022499999999999998"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.03" length="0.3"/></geometry>
    </visual>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="18.4" velocity="6.981317007977318"/>
  </joint>
  <link name="ee"/>
  <joint name="ee_fixed" type="fixed">
    <parent link="link4"/>
    <child link="ee"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
  </joint>
</robot>
