<?xml version="1.0"?>
<!-- Test robot for astro-teleop: a differently shaped upper body, 19 DoF: 3-DoF waist
     (yaw, pitch, roll), 2-DoF neck (pan, tilt), two 7-DoF arms. Base frame "mount" is
     offset and rotated from the URDF root so targets must be mapped base -> world. -->
<robot name="twin7">
  <material name="shell"><color rgba="0.7 0.75 0.9 1"/></material>
  <material name="dark"><color rgba="0.2 0.2 0.25 1"/></material>
  <material name="accent"><color rgba="0.2 0.6 0.3 1"/></material>
  <link name="world_link">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="mount_joint" type="fixed">
    <parent link="world_link"/><child link="mount"/>
    <origin xyz="0.5 0.2 0.1" rpy="0 0 1.5707963267948966"/>
  </joint>
  <link name="mount">
    <inertial><mass value="5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.2"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="dark"/></visual>
    <visual><origin xyz="0 0 0.2" rpy="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.2"/></geometry></collision>
  </link>
  <joint name="waist_yaw" type="revolute">
    <parent link="mount"/><child link="waist_yaw_link"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.0" upper="1.0" velocity="1.2" effort="200"/>
  </joint>
  <link name="waist_yaw_link">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="waist_pitch" type="revolute">
    <parent link="waist_yaw_link"/><child link="waist_pitch_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3" upper="0.5" velocity="1.2" effort="200"/>
  </joint>
  <link name="waist_pitch_link">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="waist_roll" type="revolute">
    <parent link="waist_pitch_link"/><child link="chest"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.25" upper="0.25" velocity="1.0" effort="200"/>
  </joint>
  <link name="chest">
    <inertial><mass value="12"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.25" rpy="0 0 0"/><geometry><cylinder radius="0.13" length="0.28"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 0.11" rpy="0 0 0"/><geometry><sphere radius="0.13"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 0.39" rpy="0 0 0"/><geometry><sphere radius="0.13"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 0.25" rpy="0 0 0"/><geometry><cylinder radius="0.13" length="0.28"/></geometry></collision>
  </link>
  <joint name="neck_pan" type="revolute">
    <parent link="chest"/><child link="neck_link"/>
    <origin xyz="0 0 0.58" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.3" upper="1.3" velocity="2.0" effort="10"/>
  </joint>
  <link name="neck_link">
    <inertial><mass value="0.3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="neck_tilt" type="revolute">
    <parent link="neck_link"/><child link="skull"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="0.8" velocity="2.0" effort="10"/>
  </joint>
  <link name="skull">
    <inertial><mass value="2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0.02 0 0.1" rpy="0 0 0"/><geometry><sphere radius="0.1"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0.02 0 0.1" rpy="0 0 0"/><geometry><sphere radius="0.1"/></geometry></collision>
  </link>
  <joint name="gaze_joint" type="fixed">
    <parent link="skull"/><child link="gaze"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gaze">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="l_sh_pitch" type="revolute">
    <parent link="chest"/><child link="l_sh1"/>
    <origin xyz="0 0.24 0.46" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="1.0" velocity="2.0" effort="60"/>
  </joint>
  <link name="l_sh1">
    <inertial><mass value="0.3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="l_sh_roll" type="revolute">
    <parent link="l_sh1"/><child link="l_sh2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="2.8" velocity="2.0" effort="60"/>
  </joint>
  <link name="l_sh2">
    <inertial><mass value="0.3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="l_sh_yaw" type="revolute">
    <parent link="l_sh2"/><child link="l_humerus"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" velocity="2.5" effort="40"/>
  </joint>
  <link name="l_humerus">
    <inertial><mass value="1.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.15" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.2"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.25" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.15" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.2"/></geometry></collision>
  </link>
  <joint name="l_elbow" type="revolute">
    <parent link="l_humerus"/><child link="l_ulna"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.4" velocity="2.5" effort="40"/>
  </joint>
  <link name="l_ulna">
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.2"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.24" rpy="0 0 0"/><geometry><sphere radius="0.04"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.04" rpy="0 0 0"/><geometry><sphere radius="0.04"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.2"/></geometry></collision>
  </link>
  <joint name="l_wr_yaw" type="revolute">
    <parent link="l_ulna"/><child link="l_wr1"/>
    <origin xyz="0 0 -0.28" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" velocity="3.0" effort="10"/>
  </joint>
  <link name="l_wr1">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="l_wr_pitch" type="revolute">
    <parent link="l_wr1"/><child link="l_wr2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.3" upper="1.3" velocity="3.0" effort="10"/>
  </joint>
  <link name="l_wr2">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="l_wr_roll" type="revolute">
    <parent link="l_wr2"/><child link="l_paw"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.3" upper="1.3" velocity="3.0" effort="10"/>
  </joint>
  <link name="l_paw">
    <inertial><mass value="0.4"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry></collision>
  </link>
  <joint name="l_palm_joint" type="fixed">
    <parent link="l_paw"/><child link="l_palm"/>
    <origin xyz="0 0 -0.07" rpy="0 0 0"/>
  </joint>
  <link name="l_palm">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="l_tcp_joint" type="fixed">
    <parent link="l_paw"/><child link="l_tcp"/>
    <origin xyz="0 0 -0.12" rpy="0 0 0"/>
  </joint>
  <link name="l_tcp">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="r_sh_pitch" type="revolute">
    <parent link="chest"/><child link="r_sh1"/>
    <origin xyz="0 -0.24 0.46" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="1.0" velocity="2.0" effort="60"/>
  </joint>
  <link name="r_sh1">
    <inertial><mass value="0.3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="r_sh_roll" type="revolute">
    <parent link="r_sh1"/><child link="r_sh2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.8" upper="0.2" velocity="2.0" effort="60"/>
  </joint>
  <link name="r_sh2">
    <inertial><mass value="0.3"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="r_sh_yaw" type="revolute">
    <parent link="r_sh2"/><child link="r_humerus"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" velocity="2.5" effort="40"/>
  </joint>
  <link name="r_humerus">
    <inertial><mass value="1.5"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.15" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.2"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.25" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.05" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.15" rpy="0 0 0"/><geometry><cylinder radius="0.05" length="0.2"/></geometry></collision>
  </link>
  <joint name="r_elbow" type="revolute">
    <parent link="r_humerus"/><child link="r_ulna"/>
    <origin xyz="0 0 -0.3" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="2.4" velocity="2.5" effort="40"/>
  </joint>
  <link name="r_ulna">
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.2"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.24" rpy="0 0 0"/><geometry><sphere radius="0.04"/></geometry><material name="shell"/></visual>
    <visual><origin xyz="0 0 -0.04" rpy="0 0 0"/><geometry><sphere radius="0.04"/></geometry><material name="shell"/></visual>
    <collision><origin xyz="0 0 -0.14" rpy="0 0 0"/><geometry><cylinder radius="0.04" length="0.2"/></geometry></collision>
  </link>
  <joint name="r_wr_yaw" type="revolute">
    <parent link="r_ulna"/><child link="r_wr1"/>
    <origin xyz="0 0 -0.28" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0" upper="2.0" velocity="3.0" effort="10"/>
  </joint>
  <link name="r_wr1">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="r_wr_pitch" type="revolute">
    <parent link="r_wr1"/><child link="r_wr2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.3" upper="1.3" velocity="3.0" effort="10"/>
  </joint>
  <link name="r_wr2">
    <inertial><mass value="0.2"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="r_wr_roll" type="revolute">
    <parent link="r_wr2"/><child link="r_paw"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1.3" upper="1.3" velocity="3.0" effort="10"/>
  </joint>
  <link name="r_paw">
    <inertial><mass value="0.4"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><sphere radius="0.045"/></geometry></collision>
  </link>
  <joint name="r_palm_joint" type="fixed">
    <parent link="r_paw"/><child link="r_palm"/>
    <origin xyz="0 0 -0.07" rpy="0 0 0"/>
  </joint>
  <link name="r_palm">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="r_tcp_joint" type="fixed">
    <parent link="r_paw"/><child link="r_tcp"/>
    <origin xyz="0 0 -0.12" rpy="0 0 0"/>
  </joint>
  <link name="r_tcp">
    <inertial><mass value="0.01"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
</robot>
