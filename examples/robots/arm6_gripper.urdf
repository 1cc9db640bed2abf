<?xml version="1.0"?>
<!--
  A 6-DOF industrial-style arm (UR5-like geometry and masses; fictional, physical inertias)
  with the fixed links real files carry: a base fixed to the world, a camera on the forearm,
  a force/torque sensor, a flange, a palm and a tool frame, and a two-finger gripper whose
  prismatic finger joints branch from the palm.

  The fingers make the moving joints a tree, so lock them to load a chain:
      load_urdf("examples/robots/arm6_gripper.urdf",
                locked={"finger_left_joint": 0.01, "finger_right_joint": 0.01})
  Gravity: the default (0, 0, -9.81) m/s^2 (z up in the world frame).
-->
<robot name="arm6_gripper">
  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
  </joint>

  <link name="base_link">
    <visual><geometry><mesh filename="package://arm6/meshes/base.dae"/></geometry></visual>
    <inertial>
      <origin xyz="0 0 0.03"/>
      <mass value="4.0"/>
      <inertia ixx="0.00443" ixy="0" ixz="0" iyy="0.00443" iyz="0" izz="0.0072"/>
    </inertial>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="150" velocity="3.15" lower="-6.2832" upper="6.2832"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>
  <link name="shoulder_link">
    <collision><geometry><cylinder radius="0.06" length="0.15"/></geometry></collision>
    <inertial>
      <origin xyz="0 0.00193 -0.02561" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.010267" ixy="0.0002" ixz="0" iyy="0.010267" iyz="-0.0001" izz="0.00666"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.570796327 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="150" velocity="3.15" lower="-2.0" upper="2.0"/>
    <dynamics damping="0.5" friction="0.2"/>
  </joint>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 -0.024201 0.2125" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.22689" ixy="0" ixz="0.001" iyy="0.22689" iyz="0" izz="0.0151074"/>
    </inertial>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="150" velocity="3.15" lower="-3.1416" upper="3.1416"/>
    <dynamics damping="0.3" friction="0.1"/>
  </joint>
  <link name="forearm_link">
    <inertial>
      <origin xyz="0 0.0265 0.11993" rpy="0 0.1 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.049443" ixy="0" ixz="0" iyy="0.049443" iyz="0" izz="0.004095"/>
    </inertial>
  </link>

  <!-- a camera bolted to the forearm: a fixed side branch, merged into forearm_link -->
  <joint name="camera_joint" type="fixed">
    <parent link="forearm_link"/>
    <child link="camera_link"/>
    <origin xyz="0.05 0 0.2" rpy="0 0 1.0"/>
  </joint>
  <link name="camera_link">
    <inertial>
      <origin xyz="0.01 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0004"/>
    </inertial>
  </link>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/>
    <child link="camera_optical_frame"/>
    <origin xyz="0 0 0" rpy="-1.5708 0 -1.5708"/>
  </joint>
  <link name="camera_optical_frame"/>

  <joint name="joint4" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.570796327 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="28" velocity="3.2" lower="-3.1416" upper="3.1416"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0.110949 0.01634" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.0025599" ixy="0" ixz="0" iyy="0.0025599" iyz="0" izz="0.0021942"/>
    </inertial>
  </link>

  <joint name="joint5" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="28" velocity="3.2" lower="-3.1416" upper="3.1416"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0.0018 0.11099" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.0025599" ixy="0" ixz="0" iyy="0.0025599" iyz="0" izz="0.0021942"/>
    </inertial>
  </link>

  <joint name="joint6" type="continuous">
    <parent link="wrist_2_link"/>
    <child link="link6"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="28" velocity="3.2"/>
    <dynamics damping="0.1" friction="0.05"/>
  </joint>
  <link name="link6">
    <inertial>
      <origin xyz="0 0.001159 0" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="0.000084" ixy="0" ixz="0" iyy="0.000132" iyz="0" izz="0.000084"/>
    </inertial>
  </link>

  <!-- force/torque sensor, flange, palm, tool frame: fixed, merged into link6 -->
  <joint name="ft_joint" type="fixed">
    <parent link="link6"/>
    <child link="ft_sensor"/>
    <origin xyz="0 0.0823 0" rpy="-1.570796327 0 0"/>
  </joint>
  <link name="ft_sensor">
    <inertial>
      <origin xyz="0 0 0.015"/>
      <mass value="0.25"/>
      <inertia ixx="0.00012" ixy="0" ixz="0" iyy="0.00012" iyz="0" izz="0.0002"/>
    </inertial>
  </link>
  <joint name="flange_joint" type="fixed">
    <parent link="ft_sensor"/>
    <child link="flange"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>
  <joint name="palm_joint" type="fixed">
    <parent link="flange"/>
    <child link="palm"/>
    <origin xyz="0 0 0.01" rpy="0 0 0.7854"/>
  </joint>
  <link name="palm">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="palm"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>

  <!-- the gripper's fingers: prismatic, branching from the palm (lock them) -->
  <joint name="finger_left_joint" type="prismatic">
    <parent link="palm"/>
    <child link="finger_left"/>
    <origin xyz="0 0.02 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="20" velocity="0.1" lower="0" upper="0.04"/>
  </joint>
  <link name="finger_left">
    <inertial>
      <origin xyz="0 0.005 0.02" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.000005"/>
    </inertial>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="palm"/>
    <child link="finger_right"/>
    <origin xyz="0 -0.02 0.08" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="20" velocity="0.1" lower="0" upper="0.04"/>
  </joint>
  <link name="finger_right">
    <inertial>
      <origin xyz="0 -0.005 0.02" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.000005"/>
    </inertial>
  </link>

  <transmission name="trans1"><type>transmission_interface/SimpleTransmission</type></transmission>
  <gazebo reference="link6"><material>Gazebo/Grey</material></gazebo>
</robot>
