<?xml version="1.0"?>
<!--
  A 3-DOF planar space manipulator: the paper's 2-DOF arm (models/planar2dof.urdf,
  docs/conventions.md section 1: m1 = 20 kg, m2 = 10 kg, l1 = l2 = 1 m, effort limits
  400 / 150 N m) extended by a third, lighter link, a wrist:
    m3 = 5 kg, l3 = 0.5 m, centre of mass at r3 = l3 / 2 = 0.25 m,
    inertia about the centre of mass I3 = m3 l3^2 / 3 = 0.41666... kg m^2
    (the paper's convention I_i = m_i l_i^2 / 3, kept for the new link too),
    effort limit 60 N m.
  Why these values: halving mass and length from link 2 to link 3 continues the
  paper's 2:1 mass ratio of links 1 and 2, and keeps the arm's reach (2.5 m) close to
  the paper's. Joint 3's inertia about its own axis is m3 r3^2 + I3 = 0.729 kg m^2;
  60 N m gives it 82 rad/s^2 of authority at rest, above joint 2's 150 / 5.83 =
  26 rad/s^2 in the paper's arm, so the wrist can also hold against the reaction of
  the inner joints' swings (coupling torques), while saturation is still reached
  in large swings. Joints 1 and 2 keep the paper's limits, although joint 2 now
  carries link 3 too (so its swings are slower than in the 2-DOF arm).
  All three joints turn about z; the arm moves in the x-y plane, in space (no gravity).
-->
<robot name="planar3dof">
  <link name="base"/>

  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="20.0"/>
      <!-- izz = m1 l1^2 / 3; iyy = izz, ixx small: a slender rod along x -->
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="6.666666666666667" iyz="0" izz="6.666666666666667"/>
    </inertial>
  </link>

  <link name="link2">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="3.3333333333333335" iyz="0" izz="3.3333333333333335"/>
    </inertial>
  </link>

  <link name="link3">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="5.0"/>
      <!-- izz = m3 l3^2 / 3 = 5 * 0.25 / 3 -->
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.4166666666666667" iyz="0" izz="0.4166666666666667"/>
    </inertial>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="400" velocity="100"/>
  </joint>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <!-- l1 = 1 m: the elbow sits at the end of link 1 -->
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="100"/>
  </joint>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <!-- l2 = 1 m: the wrist sits at the end of link 2 -->
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="60" velocity="100"/>
  </joint>
</robot>
