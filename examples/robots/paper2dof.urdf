<?xml version="1.0"?>
<!--
  The 2-DOF planar arm of the paper (§6; SPEC §1; afxntsm_jax.paper_plant(), true masses).

  Frames: the arm moves in the x-y plane of base_link; both joints turn about +z, and
  q = 0 is the arm stretched along +x. Angles are measured from the horizontal (+x), so
  gravity acts along -y: load with
      load_urdf("examples/robots/paper2dof.urdf", gravity=(0, -9.8, 0))
  which gives G1 = (m1 r1 + m2 l1) g cos q1 + m2 r2 g cos(q1 + q2), G2 = m2 r2 g cos(q1 + q2).

  l1 = l2 = 1 m, r1 = 0.5 m, r2 = 0.85 m (centres of mass along each link),
  m1 = 0.5 kg, m2 = 1.5 kg, J1 = J2 = 5 kg m^2 about the centre of mass and the joint
  axis (izz). Motion is planar, so ixx and iyy never enter; they are chosen physical
  (a rod along x: small ixx, iyy = izz).
-->
<robot name="paper2dof">
  <link name="base_link"/>

  <joint name="q1" type="continuous">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="5" iyz="0" izz="5"/>
    </inertial>
  </link>

  <joint name="q2" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.85 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="5" iyz="0" izz="5"/>
    </inertial>
  </link>

  <!-- end effector at the tip of link 2 (l2 = 1 m): massless, merged into link2 -->
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="1 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
