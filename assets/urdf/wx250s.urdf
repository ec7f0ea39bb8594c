<?xml version="1.0"?>
<!-- WidowX 250 S (ALOHA2 leader): written for geomvla from the published Interbotix kinematics
     (joint origins, axes, limits, link masses); visual/collision geometry is simple primitives and
     each inertia is that of its primitive at the link mass with uniform density.
     Finger joints are prismatic: the value is the distance of each finger's inner face from the
     gripper centre line (0 = closed, 0.03 m = fully open). ee_gripper_link is the tool centre point. -->
<robot name="wx250s">
  <material name="black"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="grey"><color rgba="0.55 0.55 0.58 1"/></material>
  <material name="silver"><color rgba="0.8 0.8 0.82 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.036" rpy="0 0 0"/>
      <mass value="0.538736"/>
      <inertia ixx="1.113e-03" ixy="0" ixz="0" iyy="1.113e-03" iyz="0" izz="1.760e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.036" rpy="0 0 0"/>
      <geometry><box size="0.14 0.14 0.072"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.036" rpy="0 0 0"/>
      <geometry><box size="0.14 0.14 0.072"/></geometry>
    </collision>
  </link>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.019325" rpy="0 0 0"/>
      <mass value="0.480879"/>
      <inertia ixx="2.719e-04" ixy="0" ixz="0" iyy="2.719e-04" iyz="0" izz="4.241e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.019325" rpy="0 0 0"/>
      <geometry><cylinder radius="0.042" length="0.03865"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.019325" rpy="0 0 0"/>
      <geometry><cylinder radius="0.042" length="0.03865"/></geometry>
    </collision>
  </link>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <mass value="0.430811"/>
      <inertia ixx="2.307e-03" ixy="0" ixz="0" iyy="2.307e-03" iyz="0" izz="1.267e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <geometry><box size="0.042 0.042 0.25"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <geometry><box size="0.042 0.042 0.25"/></geometry>
    </collision>
    <visual>
      <origin xyz="0.024875 0 0.25" rpy="0 0 0"/>
      <geometry><box size="0.09175 0.042 0.042"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0.024875 0 0.25" rpy="0 0 0"/>
      <geometry><box size="0.09175 0.042 0.042"/></geometry>
    </collision>
  </link>
  <link name="upper_forearm_link">
    <inertial>
      <origin xyz="0.0875 0 0" rpy="0 0 0"/>
      <mass value="0.234589"/>
      <inertia ixx="5.587e-05" ixy="0" ixz="0" iyy="6.266e-04" iyz="0" izz="6.266e-04"/>
    </inertial>
    <visual>
      <origin xyz="0.0875 0 0" rpy="0 0 0"/>
      <geometry><box size="0.175 0.0378 0.0378"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0.0875 0 0" rpy="0 0 0"/>
      <geometry><box size="0.175 0.0378 0.0378"/></geometry>
    </collision>
  </link>
  <link name="lower_forearm_link">
    <inertial>
      <origin xyz="0.0375 0 0" rpy="0 0 0"/>
      <mass value="0.220991"/>
      <inertia ixx="3.119e-05" ixy="0" ixz="0" iyy="1.192e-04" iyz="0" izz="1.192e-04"/>
    </inertial>
    <visual>
      <origin xyz="0.0375 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.0168" length="0.075"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0.0375 0 0" rpy="0 1.570796 0"/>
      <geometry><cylinder radius="0.0168" length="0.075"/></geometry>
    </collision>
  </link>
  <link name="wrist_link">
    <inertial>
      <origin xyz="0.0325 0 0" rpy="0 0 0"/>
      <mass value="0.084957"/>
      <inertia ixx="1.599e-05" ixy="0" ixz="0" iyy="3.790e-05" iyz="0" izz="3.790e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.0325 0 0" rpy="0 0 0"/>
      <geometry><box size="0.065 0.0336 0.0336"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0.0325 0 0" rpy="0 0 0"/>
      <geometry><box size="0.065 0.0336 0.0336"/></geometry>
    </collision>
  </link>
  <link name="gripper_link">
    <inertial>
      <origin xyz="0.0215 0 0" rpy="0 0 0"/>
      <mass value="0.110084"/>
      <inertia ixx="4.770e-05" ixy="0" ixz="0" iyy="3.164e-05" iyz="0" izz="4.999e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.0215 0 0" rpy="0 0 0"/>
      <geometry><box size="0.043 0.06 0.04"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0.0215 0 0" rpy="0 0 0"/>
      <geometry><box size="0.043 0.06 0.04"/></geometry>
    </collision>
  </link>
  <link name="ee_arm_link">
  </link>
  <link name="gripper_prop_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.008"/>
      <inertia ixx="1.133e-06" ixy="0" ixz="0" iyy="1.333e-07" iyz="0" izz="1.133e-06"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.01 0.04 0.01"/></geometry>
      <material name="silver"/>
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.01 0.04 0.01"/></geometry>
    </collision>
  </link>
  <link name="gripper_bar_link">
    <inertial>
      <origin xyz="0.01 0 0" rpy="0 0 0"/>
      <mass value="0.034"/>
      <inertia ixx="2.550e-05" ixy="0" ixz="0" iyy="3.683e-06" iyz="0" izz="2.408e-05"/>
    </inertial>
    <visual>
      <origin xyz="0.01 0 0" rpy="0 0 0"/>
      <geometry><box size="0.02 0.09 0.03"/></geometry>
      <material name="black"/>
    </visual>
    <collision>
      <origin xyz="0.01 0 0" rpy="0 0 0"/>
      <geometry><box size="0.02 0.09 0.03"/></geometry>
    </collision>
  </link>
  <link name="fingers_link">
  </link>
  <link name="ee_gripper_link">
  </link>
  <link name="left_finger_link">
    <inertial>
      <origin xyz="0.02 0.005 0" rpy="0 0 0"/>
      <mass value="0.016246"/>
      <inertia ixx="7.906e-07" ixy="0" ixz="0" iyy="4.040e-06" iyz="0" izz="3.520e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.02 0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.022"/></geometry>
      <material name="silver"/>
    </visual>
    <collision>
      <origin xyz="0.02 0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.022"/></geometry>
    </collision>
  </link>
  <link name="right_finger_link">
    <inertial>
      <origin xyz="0.02 -0.005 0" rpy="0 0 0"/>
      <mass value="0.016246"/>
      <inertia ixx="7.906e-07" ixy="0" ixz="0" iyy="4.040e-06" iyz="0" izz="3.520e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.02 -0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.022"/></geometry>
      <material name="silver"/>
    </visual>
    <collision>
      <origin xyz="0.02 -0.005 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.01 0.022"/></geometry>
    </collision>
  </link>
  <joint name="waist" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.072" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="10" velocity="3.14"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.03865" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.88496" upper="1.98968" effort="20" velocity="3.14"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="upper_forearm_link"/>
    <origin xyz="0.04975 0 0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.14675" upper="1.6057" effort="15" velocity="3.14"/>
  </joint>
  <joint name="forearm_roll" type="revolute">
    <parent link="upper_forearm_link"/>
    <child link="lower_forearm_link"/>
    <origin xyz="0.175 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="2" velocity="3.14"/>
  </joint>
  <joint name="wrist_angle" type="revolute">
    <parent link="lower_forearm_link"/>
    <child link="wrist_link"/>
    <origin xyz="0.075 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.74533" upper="2.14675" effort="5" velocity="3.14"/>
  </joint>
  <joint name="wrist_rotate" type="revolute">
    <parent link="wrist_link"/>
    <child link="gripper_link"/>
    <origin xyz="0.065 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="1" velocity="3.14"/>
  </joint>
  <joint name="ee_arm" type="fixed">
    <parent link="gripper_link"/>
    <child link="ee_arm_link"/>
    <origin xyz="0.043 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="gripper" type="continuous">
    <parent link="ee_arm_link"/>
    <child link="gripper_prop_link"/>
    <origin xyz="0.0055 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <joint name="gripper_bar" type="fixed">
    <parent link="ee_arm_link"/>
    <child link="gripper_bar_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="ee_bar" type="fixed">
    <parent link="gripper_bar_link"/>
    <child link="fingers_link"/>
    <origin xyz="0.023 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="ee_gripper" type="fixed">
    <parent link="fingers_link"/>
    <child link="ee_gripper_link"/>
    <origin xyz="0.027575 0 0" rpy="0 0 0"/>
  </joint>
  <joint name="left_finger" type="prismatic">
    <parent link="fingers_link"/>
    <child link="left_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.03" effort="5" velocity="0.2"/>
  </joint>
  <joint name="right_finger" type="prismatic">
    <parent link="fingers_link"/>
    <child link="right_finger_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.03" effort="5" velocity="0.2"/>
    <mimic joint="left_finger" multiplier="1" offset="0"/>
  </joint>
</robot>
