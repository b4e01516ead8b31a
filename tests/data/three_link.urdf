<?xml version="1.0"?>
<!--
  A small 3-joint arm for flexasm's kinematics tests (written for flexasm).
  joint_1: revolute about z, 0.1 m above the base
  joint_2: revolute about y, 0.5 m above joint_1
  joint_3: prismatic along x, 0.4 m along x from joint_2
  tool:    fixed, 0.1 m along x from joint_3's link, rotated +90 deg about y
  Hand-computed FK, with L = 0.5 + q3:
    p_BT = (cos q1 L cos q2, sin q1 L cos q2, 0.6 - L sin q2)
    R_BT = Rz(q1) Ry(q2 + pi/2)
-->
<robot name="three_link">
  <link name="base_link">
    <inertial><mass value="2.0"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0.25"/><mass value="1.0"/><inertia ixx="0.02" iyy="0.02" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0.2 0 0"/><mass value="1.0"/><inertia ixx="0.005" iyy="0.02" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0.05 0 0"/><mass value="0.5"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="tool"/>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="50" velocity="1.0"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="30" velocity="1.0"/>
  </joint>
  <joint name="joint_3" type="prismatic">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="0.2" effort="100" velocity="0.5"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link_3"/><child link="tool"/>
    <origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
</robot>
