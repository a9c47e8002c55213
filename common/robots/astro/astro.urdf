<?xml version="1.0"?>
<!--
  Astro-like upper-body humanoid on a table-top pedestal, 17 actuated DoF:
  torso pitch, torso yaw, neck yaw/pitch/roll, and per arm shoulder pitch/roll/yaw,
  elbow, forearm (wrist) roll, wrist pitch. Human-scale dimensions [m], limits [rad], [rad/s].
  Zero configuration: upright, arms hanging down. Base frame: x forward, y left, z up.
  Collision geometry: spheres and cylinders; the robot config reads collision cylinders as
  capsules (URDF has no capsule element), the visual geometry draws the same capsules as
  a cylinder plus two spheres. Written by hand with a throw-away generator; edit freely.
-->
<robot name="astro">
  <material name="shell"><color rgba="0.85 0.86 0.88 1"/></material>
  <material name="dark"><color rgba="0.15 0.16 0.18 1"/></material>
  <material name="accent"><color rgba="0.95 0.45 0.1 1"/></material>
  <link name="base_link">
    <inertial><mass value="10"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.01" rpy="0 0 0"/><geometry><box size="0.30 0.30 0.02"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.14" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.12"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.08" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.2" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.14" rpy="0 0 0"/><geometry><cylinder radius="0.08" length="0.12"/></geometry></collision>
  </link>
  <joint name="torso_pitch" type="revolute">
    <parent link="base_link"/><child link="torso_pitch_link"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.35" upper="0.6" velocity="1.5" effort="200"/>
  </joint>
  <link name="torso_pitch_link">
    <inertial><mass value="2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="torso_yaw" type="revolute">
    <parent link="torso_pitch_link"/><child link="torso_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.2" velocity="1.5" effort="150"/>
  </joint>
  <link name="torso_link">
    <inertial><mass value="15"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.16" rpy="0 0 0"/><geometry><cylinder radius="0.12" length="0.16"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 0.08" rpy="0 0 0"/><geometry><sphere radius="0.12"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 0.24" rpy="0 0 0"/><geometry><sphere radius="0.12"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 0.42" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.12" length="0.18"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 -0.09 0.42" rpy="0 0 0"/><geometry><sphere radius="0.12"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0.09 0.42" rpy="0 0 0"/><geometry><sphere radius="0.12"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 0.16" rpy="0 0 0"/><geometry><cylinder radius="0.12" length="0.16"/></geometry></collision>
    <collision><origin xyz="0 0 0.42" rpy="1.5707963267948966 0 0"/><geometry><cylinder radius="0.12" length="0.18"/></geometry></collision>
  </link>
  <joint name="neck_yaw" type="revolute">
    <parent link="torso_link"/><child link="neck_yaw_link"/>
    <origin xyz="0 0 0.62" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.2" upper="1.2" velocity="2.5" effort="20"/>
  </joint>
  <link name="neck_yaw_link">
    <inertial><mass value="0.3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.04" rpy="0 0 0"/><geometry><cylinder radius="0.035" length="0.08"/></geometry><material name="dark"/></visual>
  </link>
  <joint name="neck_pitch" type="revolute">
    <parent link="neck_yaw_link"/><child link="neck_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="0.7" velocity="2.5" effort="20"/>
  </joint>
  <link name="neck_pitch_link">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="neck_roll" type="revolute">
    <parent link="neck_pitch_link"/><child link="head_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.4" upper="0.4" velocity="2.5" effort="20"/>
  </joint>
  <link name="head_link">
    <inertial><mass value="3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><sphere radius="0.11"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0.1 0 0.12" rpy="0 0 0"/><geometry><box size="0.04 0.16 0.05"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><sphere radius="0.11"/></geometry></collision>
  </link>
  <joint name="head_frame" type="fixed">
    <parent link="head_link"/><child link="head"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="head">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="head_camera_frame" type="fixed">
    <parent link="head_link"/><child link="head_camera"/>
    <origin xyz="0.11 0 0.12" rpy="0 0 0"/>
  </joint>
  <link name="head_camera">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="left_shoulder_pitch" type="revolute">
    <parent link="torso_link"/><child link="left_shoulder_pitch_link"/>
    <origin xyz="0 0.22 0.50" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="0.8" velocity="2.5" effort="80"/>
  </joint>
  <link name="left_shoulder_pitch_link">
    <inertial><mass value="0.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry><material name="accent"/></visual>
  </link>
  <joint name="left_shoulder_roll" type="revolute">
    <parent link="left_shoulder_pitch_link"/><child link="left_shoulder_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.3" upper="2.6" velocity="2.5" effort="80"/>
  </joint>
  <link name="left_shoulder_roll_link">
    <inertial><mass value="0.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="left_shoulder_yaw" type="revolute">
    <parent link="left_shoulder_roll_link"/><child link="left_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" velocity="3.0" effort="60"/>
  </joint>
  <link name="left_upper_arm">
    <inertial><mass value="1.8"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.18"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.23" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.18"/></geometry></collision>
  </link>
  <joint name="left_elbow" type="revolute">
    <parent link="left_upper_arm"/><child link="left_forearm"/>
    <origin xyz="0 0 -0.28" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.5" velocity="3.0" effort="60"/>
  </joint>
  <link name="left_forearm">
    <inertial><mass value="1.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.13" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.17"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.215" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.045" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.13" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.17"/></geometry></collision>
  </link>
  <joint name="left_wrist_roll" type="revolute">
    <parent link="left_forearm"/><child link="left_wrist_roll_link"/>
    <origin xyz="0 0 -0.26" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.8" upper="1.8" velocity="4.0" effort="20"/>
  </joint>
  <link name="left_wrist_roll_link">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="left_wrist_pitch" type="revolute">
    <parent link="left_wrist_roll_link"/><child link="left_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2" upper="1.2" velocity="4.0" effort="20"/>
  </joint>
  <link name="left_hand">
    <inertial><mass value="0.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.06" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.035" length="0.04"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="-0.02 0 -0.06" rpy="0 0 0"/><geometry><sphere radius="0.035"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0.02 0 -0.06" rpy="0 0 0"/><geometry><sphere radius="0.035"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 -0.06" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.035" length="0.04"/></geometry></collision>
  </link>
  <joint name="left_finger_a_joint" type="fixed">
    <parent link="left_hand"/><child link="left_finger_a"/>
    <origin xyz="0.027 0 -0.12" rpy="0 0 0"/>
  </joint>
  <link name="left_finger_a">
    <inertial><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 -0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry></collision>
  </link>
  <joint name="left_finger_b_joint" type="fixed">
    <parent link="left_hand"/><child link="left_finger_b"/>
    <origin xyz="-0.027 0 -0.12" rpy="0 0 0"/>
  </joint>
  <link name="left_finger_b">
    <inertial><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 -0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry></collision>
  </link>
  <joint name="left_palm_frame" type="fixed">
    <parent link="left_hand"/><child link="left_palm"/>
    <origin xyz="0 0 -0.06" rpy="0 0 0"/>
  </joint>
  <link name="left_palm">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="left_tool_frame" type="fixed">
    <parent link="left_hand"/><child link="left_tool"/>
    <origin xyz="0 0 -0.15" rpy="0 0 0"/>
  </joint>
  <link name="left_tool">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="right_shoulder_pitch" type="revolute">
    <parent link="torso_link"/><child link="right_shoulder_pitch_link"/>
    <origin xyz="0 -0.22 0.50" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="0.8" velocity="2.5" effort="80"/>
  </joint>
  <link name="right_shoulder_pitch_link">
    <inertial><mass value="0.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry><material name="accent"/></visual>
  </link>
  <joint name="right_shoulder_roll" type="revolute">
    <parent link="right_shoulder_pitch_link"/><child link="right_shoulder_roll_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.6" upper="0.3" velocity="2.5" effort="80"/>
  </joint>
  <link name="right_shoulder_roll_link">
    <inertial><mass value="0.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="right_shoulder_yaw" type="revolute">
    <parent link="right_shoulder_roll_link"/><child link="right_upper_arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" velocity="3.0" effort="60"/>
  </joint>
  <link name="right_upper_arm">
    <inertial><mass value="1.8"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.18"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.23" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.18"/></geometry></collision>
  </link>
  <joint name="right_elbow" type="revolute">
    <parent link="right_upper_arm"/><child link="right_forearm"/>
    <origin xyz="0 0 -0.28" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.5" velocity="3.0" effort="60"/>
  </joint>
  <link name="right_forearm">
    <inertial><mass value="1.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.13" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.17"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.215" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.045" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.13" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.17"/></geometry></collision>
  </link>
  <joint name="right_wrist_roll" type="revolute">
    <parent link="right_forearm"/><child link="right_wrist_roll_link"/>
    <origin xyz="0 0 -0.26" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.8" upper="1.8" velocity="4.0" effort="20"/>
  </joint>
  <link name="right_wrist_roll_link">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="right_wrist_pitch" type="revolute">
    <parent link="right_wrist_roll_link"/><child link="right_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2" upper="1.2" velocity="4.0" effort="20"/>
  </joint>
  <link name="right_hand">
    <inertial><mass value="0.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.06" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.035" length="0.04"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="-0.02 0 -0.06" rpy="0 0 0"/><geometry><sphere radius="0.035"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0.02 0 -0.06" rpy="0 0 0"/><geometry><sphere radius="0.035"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 -0.06" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.035" length="0.04"/></geometry></collision>
  </link>
  <joint name="right_finger_a_joint" type="fixed">
    <parent link="right_hand"/><child link="right_finger_a"/>
    <origin xyz="0.027 0 -0.12" rpy="0 0 0"/>
  </joint>
  <link name="right_finger_a">
    <inertial><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 -0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry></collision>
  </link>
  <joint name="right_finger_b_joint" type="fixed">
    <parent link="right_hand"/><child link="right_finger_b"/>
    <origin xyz="-0.027 0 -0.12" rpy="0 0 0"/>
  </joint>
  <link name="right_finger_b">
    <inertial><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 -0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.025" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><cylinder radius="0.012" length="0.05"/></geometry></collision>
  </link>
  <joint name="right_palm_frame" type="fixed">
    <parent link="right_hand"/><child link="right_palm"/>
    <origin xyz="0 0 -0.06" rpy="0 0 0"/>
  </joint>
  <link name="right_palm">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="right_tool_frame" type="fixed">
    <parent link="right_hand"/><child link="right_tool"/>
    <origin xyz="0 0 -0.15" rpy="0 0 0"/>
  </joint>
  <link name="right_tool">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
</robot>
