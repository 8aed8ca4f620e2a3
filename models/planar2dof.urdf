<?xml version="1.0"?>
<!--
  The 2-DOF planar space manipulator of Steffen et al., "A Genetic Fuzzy-Enabled
  Framework on Robotic Manipulation for In-Space Servicing" (Table 1), as fixed by
  SPEC section 1: m1 = 20 kg, m2 = 10 kg, l1 = l2 = 1 m, centre of mass at l_i / 2,
  inertia about the centre of mass I_i = m_i l_i^2 / 3 (the paper's value, kept as
  printed), effort limits 400 / 150 N m. Both joints turn about z; the arm moves in
  the x-y plane, so gravity (off by default, space) would act in that plane.
-->
<robot name="planar2dof">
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
</robot>
