<!--
  KUKA LBR iiwa 14 R820, written for flexasm.

  Kinematics: joint origins and axes of the pybullet / Drake `kuka_iiwa/model.urdf`
  (BSD-2; derived from lbr_iiwa.urdf.xacro, (c) 2015 R. Krug and T. Stoyanov, AASS,
  Orebro University), rpy converted to quaternions (extrinsic XYZ).
  Flange A: 0.045 m beyond joint 7 along its axis (KUKA media flange).
  Joint limits: +-170/120/170/120/170/120/175 deg; torque limits 320/320/176/176/110/40/40 Nm
  (KUKA LBR iiwa 14 R820 specification).
  Inertias: masses, centres of mass and diagonal inertias of the same URDF (not a
  datasheet: plausible values; link 0 is fixed to the world, so its mass is irrelevant).
  Armature (reflected rotor inertia) and joint damping: plausible values chosen by
  flexasm, not from KUKA; the URDF gives damping 0.5 Nms/rad.
  Collision: one capsule per link between consecutive joint origins (radii chosen to
  enclose the housing); arm geoms collide neither with each other nor with the held part
  (contype 2, conaffinity 0), only with environment geoms whose conaffinity has bit 2.
-->
<mujoco model="iiwa14">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="iiwa">
      <joint type="hinge" axis="0 0 1" damping="0.5" armature="0.1"/>
      <geom type="capsule" contype="2" conaffinity="0" group="0" rgba="1 0.42 0.04 1" density="0"/>
      <motor ctrllimited="true"/>
    </default>
  </default>

  <worldbody>
    <body name="iiwa_link_0" childclass="iiwa">
      <inertial pos="-0.1 0 0.07" mass="5.0" diaginertia="0.05 0.06 0.03"/>
      <geom name="iiwa_link_0_col" type="cylinder" size="0.1 0.07875" pos="0 0 0.07875" rgba="0.2 0.2 0.2 1"/>
      <body name="iiwa_link_1" pos="0 0 0.1575">
        <inertial pos="0 -0.03 0.12" mass="4" diaginertia="0.1 0.09 0.02"/>
        <joint name="iiwa_joint_1" range="-2.96706 2.96706" armature="0.15"/>
        <geom name="iiwa_link_1_col" size="0.07" fromto="0 0 0.03 0 0 0.2025"/>
        <body name="iiwa_link_2" pos="0 0 0.2025" quat="0 0 0.70710678 0.70710678">
          <inertial pos="0.0003 0.059 0.042" mass="4" diaginertia="0.05 0.018 0.044"/>
          <joint name="iiwa_joint_2" range="-2.0944 2.0944" armature="0.15"/>
          <geom name="iiwa_link_2_col" size="0.07" fromto="0 0 0 0 0.2045 0"/>
          <body name="iiwa_link_3" pos="0 0.2045 0" quat="0 0 0.70710678 0.70710678">
            <inertial pos="0 0.03 0.13" mass="3" diaginertia="0.08 0.075 0.01"/>
            <joint name="iiwa_joint_3" range="-2.96706 2.96706"/>
            <geom name="iiwa_link_3_col" size="0.065" fromto="0 0 0.03 0 0 0.2155"/>
            <body name="iiwa_link_4" pos="0 0 0.2155" quat="0.70710678 0.70710678 0 0">
              <inertial pos="0 0.067 0.034" mass="2.7" diaginertia="0.03 0.01 0.029"/>
              <joint name="iiwa_joint_4" range="-2.0944 2.0944"/>
              <geom name="iiwa_link_4_col" size="0.065" fromto="0 0 0 0 0.1845 0"/>
              <body name="iiwa_link_5" pos="0 0.1845 0" quat="0 0 0.70710678 0.70710678">
                <inertial pos="0.0001 0.021 0.076" mass="1.7" diaginertia="0.02 0.018 0.005"/>
                <joint name="iiwa_joint_5" range="-2.96706 2.96706" armature="0.05"/>
                <geom name="iiwa_link_5_col" size="0.06" fromto="0 0 0.03 0 0 0.2155"/>
                <body name="iiwa_link_6" pos="0 0 0.2155" quat="0.70710678 0.70710678 0 0">
                  <inertial pos="0 0.0006 0.0004" mass="1.8" diaginertia="0.005 0.0036 0.0047"/>
                  <joint name="iiwa_joint_6" range="-2.0944 2.0944" armature="0.05"/>
                  <geom name="iiwa_link_6_col" size="0.06" fromto="0 0 0 0 0.081 0"/>
                  <body name="iiwa_link_7" pos="0 0.081 0" quat="0 0 0.70710678 0.70710678">
                    <inertial pos="0 0 0.02" mass="0.3" diaginertia="0.001 0.001 0.001"/>
                    <joint name="iiwa_joint_7" range="-3.05433 3.05433" armature="0.05"/>
                    <geom name="iiwa_link_7_col" size="0.045" fromto="0 0 0 0 0 0.03"/>
                    <!-- Flange frame A: 0.045 m beyond joint 7 along its axis. -->
                    <body name="flange" pos="0 0 0.045">
                      <site name="flange" size="0.005" rgba="0 1 0 1"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="iiwa_motor_1" joint="iiwa_joint_1" ctrlrange="-320 320" class="iiwa"/>
    <motor name="iiwa_motor_2" joint="iiwa_joint_2" ctrlrange="-320 320" class="iiwa"/>
    <motor name="iiwa_motor_3" joint="iiwa_joint_3" ctrlrange="-176 176" class="iiwa"/>
    <motor name="iiwa_motor_4" joint="iiwa_joint_4" ctrlrange="-176 176" class="iiwa"/>
    <motor name="iiwa_motor_5" joint="iiwa_joint_5" ctrlrange="-110 110" class="iiwa"/>
    <motor name="iiwa_motor_6" joint="iiwa_joint_6" ctrlrange="-40 40" class="iiwa"/>
    <motor name="iiwa_motor_7" joint="iiwa_joint_7" ctrlrange="-40 40" class="iiwa"/>
  </actuator>
</mujoco>
