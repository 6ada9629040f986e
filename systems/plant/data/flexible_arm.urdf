<?xml version="1.0"?>
<robot name="flexible_joint_arm" xmlns:drake="http://drake.mit.edu">
  <link name="base"/>
  <joint name="base_weld" type="fixed"><parent link="world"/><child link="base"/></joint>
  <link name="rotor_1">
    <visual>
      <origin xyz="0 0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.08" radius="0.045"/></geometry>
      <material name="motor"><color rgba="0.25 0.25 0.28 1"/></material>
    </visual>
  </link>
  <joint name="motor_1" type="continuous">
    <parent link="base"/>
    <child link="rotor_1"/>
    <origin xyz="0.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="15.88"/>
  </joint>
  <joint name="spring_1" type="continuous">
    <parent link="rotor_1"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="15.88"/>
  </joint>
  <link name="link_1">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="1.61" ixy="0" ixz="0" iyy="1.61" iyz="0" izz="1.61"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder length="0.4" radius="0.02"/></geometry>
      <material name="link_1"><color rgba="0.12 0.47 0.71 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.05" radius="0.03"/></geometry>
      <material name="hub_1"><color rgba="0.6 0.6 0.62 1"/></material>
    </visual>
  </link>
  <transmission name="transmission_1">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="motor_1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="motor_1">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
      <drake:rotor_inertia value="0.000245"/>
      <drake:gear_ratio value="161.0"/>
    </actuator>
  </transmission>

  <link name="rotor_2">
    <visual>
      <origin xyz="0 0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.08" radius="0.045"/></geometry>
      <material name="motor"><color rgba="0.25 0.25 0.28 1"/></material>
    </visual>
  </link>
  <joint name="motor_2" type="continuous">
    <parent link="link_1"/>
    <child link="rotor_2"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="6.52"/>
  </joint>
  <joint name="spring_2" type="continuous">
    <parent link="rotor_2"/>
    <child link="link_2"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="6.52"/>
  </joint>
  <link name="link_2">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.32" ixy="0" ixz="0" iyy="0.32" iyz="0" izz="0.32"/>
    </inertial>
    <visual>
      <origin xyz="0.2 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder length="0.4" radius="0.02"/></geometry>
      <material name="link_2"><color rgba="0.85 0.37 0.01 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.05" radius="0.03"/></geometry>
      <material name="hub_2"><color rgba="0.6 0.6 0.62 1"/></material>
    </visual>
  </link>
  <transmission name="transmission_2">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="motor_2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="motor_2">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
      <drake:rotor_inertia value="7.62e-05"/>
      <drake:gear_ratio value="121.0"/>
    </actuator>
  </transmission>

</robot>
