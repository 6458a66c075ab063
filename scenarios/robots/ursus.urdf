<?xml version="1.0"?>
<!--
  Ursus-like mobile manipulator for robocog (pybullet and pinocchio read this same file).
  Frames: right-handed, x forward, y left, z up; base_link origin on the floor at the base
  centre. Collision geometry is primitives only; the one mesh (the hand tag's textured
  quad, meshes/tag_plate.obj, a unit square in its xy plane) is visual only. Inertias are
  solid-body formulas of the link's main shape with the stated mass.
  Arm: 7 revolute joints, axes alternating z (along the arm) and y (bend), KUKA-iiwa-like,
  shoulder (arm_base_link) at 0.06 -0.22 1.05 m; at zero angles the arm hangs straight down
  beside the torso. Reach from the shoulder pitch joint to grasp_frame 0.65 m.
  Head camera: camera_link (x forward) and camera_optical_frame (z forward, x right, y down).
  Gripper: two prismatic fingers (finger_left_joint, finger_right_joint, 0..0.05 m each,
  25 N) at the end of the hand; pinch_frame is the point between the fingertips.
  Hand tag: tag36h11 plate 0.08 m square on the back of the hand, on an 18 mm mount so that
  its face is above the wrist (radius 35 mm) and the wrist does not hide its near edge from
  the head camera (hand_tag_link frame is the tag frame: z out of the face, x right, y toward
  the fingertips = tag 'up').
-->
<robot name="ursus">
  <material name="base_grey"><color rgba="0.25 0.27 0.30 1"/></material>
  <material name="body_white"><color rgba="0.85 0.86 0.88 1"/></material>
  <material name="arm_blue"><color rgba="0.20 0.40 0.75 1"/></material>
  <material name="joint_dark"><color rgba="0.15 0.15 0.17 1"/></material>
  <material name="laser_black"><color rgba="0.05 0.05 0.05 1"/></material>
  <material name="lens_black"><color rgba="0.02 0.02 0.02 1"/></material>
  <material name="tag_white"><color rgba="1 1 1 1"/></material>
  <!-- omnidirectional base: heavy, centre of mass 0.10 m above the floor -->
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="80"/>
      <inertia ixx="2.168" ixy="0" ixz="0" iyy="2.168" iyz="0" izz="3.136"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.28" length="0.3"/></geometry>
      <material name="base_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><cylinder radius="0.28" length="0.3"/></geometry>
    </collision>
  </link>
  <joint name="laser_joint" type="fixed">
    <parent link="base_link"/>
    <child link="laser_link"/>
    <origin xyz="0.22 0 0.2" rpy="0 0 0"/>
  </joint>
  <!-- 2D laser, scan plane = its xy plane; inside the base shell, so no collision -->
  <link name="laser_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0001075" ixy="0" ixz="0" iyy="0.0001075" iyz="0" izz="0.000135"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.03" length="0.04"/></geometry>
      <material name="laser_black"/>
    </visual>
  </link>
  <joint name="torso_joint" type="fixed">
    <parent link="base_link"/>
    <child link="torso_link"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
  </joint>
  <!-- column from the base top to 1.10 m with a shoulder yoke -->
  <link name="torso_link">
    <inertial>
      <origin xyz="0 0 0.4" rpy="0 0 0"/>
      <mass value="12"/>
      <inertia ixx="0.6643" ixy="0" ixz="0" iyy="0.6643" iyz="0" izz="0.0486"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.4" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.8"/></geometry>
      <material name="body_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.4" rpy="0 0 0"/>
      <geometry><cylinder radius="0.09" length="0.8"/></geometry>
    </collision>
    <visual>
      <origin xyz="0 0 0.75" rpy="0 0 0"/>
      <geometry><box size="0.16 0.3 0.14"/></geometry>
      <material name="body_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.75" rpy="0 0 0"/>
      <geometry><box size="0.16 0.3 0.14"/></geometry>
    </collision>
  </link>
  <joint name="head_pan_joint" type="revolute">
    <parent link="torso_link"/>
    <child link="head_pan_link"/>
    <origin xyz="0 0 0.8" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.6" upper="1.6" effort="10" velocity="2"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <!-- neck -->
  <link name="head_pan_link">
    <inertial>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0011375" ixy="0" ixz="0" iyy="0.0011375" iyz="0" izz="0.0004"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.15"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.075" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.15"/></geometry>
    </collision>
  </link>
  <joint name="head_tilt_joint" type="revolute">
    <parent link="head_pan_link"/>
    <child link="head_tilt_link"/>
    <origin xyz="0 0 0.17" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.6" upper="1.3" effort="10" velocity="2"/>
    <dynamics damping="0.1" friction="0"/>
  </joint>
  <!-- head; positive tilt looks down -->
  <link name="head_tilt_link">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00544" ixy="0" ixz="0" iyy="0.00288" iyz="0" izz="0.00544"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.12 0.2 0.12"/></geometry>
      <material name="body_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.12 0.2 0.12"/></geometry>
    </collision>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="head_tilt_link"/>
    <child link="camera_link"/>
    <origin xyz="0.065 0 0.08" rpy="0 0 0"/>
  </joint>
  <!-- RGBD camera, x forward -->
  <link name="camera_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="6.08333e-05" ixy="0" ixz="0" iyy="8.33333e-06" iyz="0" izz="5.41667e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.01 0.08 0.03"/></geometry>
      <material name="lens_black"/>
    </visual>
  </link>
  <joint name="camera_optical_joint" type="fixed">
    <parent link="camera_link"/>
    <child link="camera_optical_frame"/>
    <origin xyz="0 0 0" rpy="-1.570796327 0 -1.570796327"/>
  </joint>
  <!-- OpenCV optical frame: z forward, x right, y down -->
  <link name="camera_optical_frame">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/>
    </inertial>
  </link>
  <joint name="arm_mount_joint" type="fixed">
    <parent link="torso_link"/>
    <child link="arm_base_link"/>
    <origin xyz="0.06 -0.22 0.75" rpy="3.141592654 0 0"/>
  </joint>
  <!-- shoulder mount: z points down the hanging arm, x forward, y right -->
  <link name="arm_base_link">
    <inertial>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.000711667" ixy="0" ixz="0" iyy="0.000711667" iyz="0" izz="0.00121"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.04"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_1" type="revolute">
    <parent link="arm_base_link"/>
    <child link="arm_link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96" upper="2.96" effort="60" velocity="1.5"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="arm_link_1">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.000758333" ixy="0" ixz="0" iyy="0.000758333" iyz="0" izz="0.00125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.04"/></geometry>
      <material name="arm_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_2" type="revolute">
    <parent link="arm_link_1"/>
    <child link="arm_link_2"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09" upper="2.09" effort="60" velocity="1.5"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="arm_link_2">
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.00320938" ixy="0" ixz="0" iyy="0.00320938" iyz="0" izz="0.00151875"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <!-- shortened at the shoulder end so that the upper arm can swing +-96 deg past the
           shoulder yoke: the visual cylinder overlaps arm_link_1 there, the collision
           shape does not need to (grid coverage 54 % -> 76 %) -->
      <origin xyz="0 0 0.10" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.08"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_3" type="revolute">
    <parent link="arm_link_2"/>
    <child link="arm_link_3"/>
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96" upper="2.96" effort="30" velocity="1.5"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="arm_link_3">
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="1.3"/>
      <inertia ixx="0.00278146" ixy="0" ixz="0" iyy="0.00278146" iyz="0" izz="0.00131625"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14"/></geometry>
      <material name="arm_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_4" type="revolute">
    <parent link="arm_link_3"/>
    <child link="arm_link_4"/>
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09" upper="2.09" effort="30" velocity="1.5"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="arm_link_4">
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.00203333" ixy="0" ixz="0" iyy="0.00203333" iyz="0" izz="0.0008"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.14"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_5" type="revolute">
    <parent link="arm_link_4"/>
    <child link="arm_link_5"/>
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96" upper="2.96" effort="15" velocity="2"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="arm_link_5">
    <inertial>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <mass value="0.9"/>
      <inertia ixx="0.00183" ixy="0" ixz="0" iyy="0.00183" iyz="0" izz="0.00072"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.14"/></geometry>
      <material name="arm_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.14"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_6" type="revolute">
    <parent link="arm_link_5"/>
    <child link="arm_link_6"/>
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09" upper="2.09" effort="15" velocity="2"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="arm_link_6">
    <inertial>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000219792" ixy="0" ixz="0" iyy="0.000219792" iyz="0" izz="0.00030625"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.04"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.04"/></geometry>
    </collision>
  </link>
  <joint name="arm_joint_7" type="revolute">
    <parent link="arm_link_6"/>
    <child link="hand_link"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="10" velocity="2"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <!-- hand: z out of the wrist toward the fingertips, palm faces -x, back +x -->
  <link name="hand_link">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.000683333" ixy="0" ixz="0" iyy="0.000483333" iyz="0" izz="0.000333333"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.04 0.08 0.1"/></geometry>
      <material name="body_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><box size="0.04 0.08 0.1"/></geometry>
    </collision>
  </link>
  <joint name="grasp_joint" type="fixed">
    <parent link="hand_link"/>
    <child link="grasp_frame"/>
    <origin xyz="-0.02 0 0.05" rpy="0 0 0"/>
  </joint>
  <!-- centre of the palm, axes as hand_link (z = approach) -->
  <link name="grasp_frame">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="1e-06" ixy="0" ixz="0" iyy="1e-06" iyz="0" izz="1e-06"/>
    </inertial>
  </link>
  <!-- parallel gripper (issue #10): two fingers at the end of the hand sliding along the
       hand's y, each 0 (inner face on the hand's centre plane, closed) to 0.05 m (open, a
       0.10 m gap); force-limited (effort = the motor's force limit, N), so a closing finger
       stops on what it grips. pinocchio locks them for IK. -->
  <joint name="finger_left_joint" type="prismatic">
    <parent link="hand_link"/>
    <child link="finger_left_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.05" effort="25" velocity="0.1"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <link name="finger_left_link">
    <inertial>
      <origin xyz="0 0.006 0.035" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="2.1e-05" ixy="0" ixz="0" iyy="2.4e-05" iyz="0" izz="4.4e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0.006 0.035" rpy="0 0 0"/>
      <geometry><box size="0.03 0.012 0.07"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <origin xyz="0 0.006 0.035" rpy="0 0 0"/>
      <geometry><box size="0.03 0.012 0.07"/></geometry>
    </collision>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="hand_link"/>
    <child link="finger_right_link"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.05" effort="25" velocity="0.1"/>
    <dynamics damping="1.0" friction="0"/>
  </joint>
  <link name="finger_right_link">
    <inertial>
      <origin xyz="0 -0.006 0.035" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="2.1e-05" ixy="0" ixz="0" iyy="2.4e-05" iyz="0" izz="4.4e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.006 0.035" rpy="0 0 0"/>
      <geometry><box size="0.03 0.012 0.07"/></geometry>
      <material name="joint_dark"/>
    </visual>
    <collision>
      <origin xyz="0 -0.006 0.035" rpy="0 0 0"/>
      <geometry><box size="0.03 0.012 0.07"/></geometry>
    </collision>
  </link>
  <joint name="pinch_joint" type="fixed">
    <parent link="hand_link"/>
    <child link="pinch_frame"/>
    <origin xyz="0 0 0.14" rpy="0 0 0"/>
  </joint>
  <!-- the grasp point between the fingertips, axes as hand_link (z = approach, y = the
       fingers' closing direction) -->
  <link name="pinch_frame">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1e-07" ixy="0" ixz="0" iyy="1e-07" iyz="0" izz="1e-07"/>
    </inertial>
  </link>
  <joint name="hand_tag_joint" type="fixed">
    <parent link="hand_link"/>
    <child link="hand_tag_link"/>
    <origin xyz="0.038 0 0.06" rpy="1.570796327 0 1.570796327"/>
  </joint>
  <!-- tag plate on its mount; its frame is the tag frame, the face is its z = 0 plane -->
  <link name="hand_tag_link">
    <inertial>
      <origin xyz="0 0 -0.009" rpy="0 0 0"/>
      <mass value="0.03"/>
      <inertia ixx="1.681e-05" ixy="0" ixz="0" iyy="1.681e-05" iyz="0" izz="3.2e-05"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/tag_plate.obj" scale="0.08 0.08 1"/></geometry>
      <material name="tag_white"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.009" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.018"/></geometry>
    </collision>
  </link>
</robot>
