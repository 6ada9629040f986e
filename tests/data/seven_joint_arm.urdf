<?xml version="1.0"?>
<!-- A 7-joint serial arm for the tests (iiwa-like masses and lengths, axes alternating z/y).
     Rigid joints, no world joint (the converter welds the base), meshes that do not exist. -->
<robot name="seven_joint_arm">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <link name="base_link">
    <inertial><origin xyz="-0.1 0 0.07" rpy="0 0 0"/><mass value="5.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.03"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/base_link.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/base_link_collision.stl"/></geometry></collision>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="link_1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96" upper="2.96" effort="320" velocity="1.48"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_1">
    <inertial><origin xyz="0.0 -0.03 0.12" rpy="0 0 0"/><mass value="4.0"/>
      <inertia ixx="0.0336" ixy="0.0" ixz="0.0" iyy="0.0336" iyz="0.0" izz="0.0072"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_1.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_1.obj"/></geometry></collision>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09" upper="2.09" effort="320" velocity="1.48"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_2">
    <inertial><origin xyz="0.0 0.035 0.09" rpy="0 0 0"/><mass value="4.0"/>
      <inertia ixx="0.0169333" ixy="0.001" ixz="0.0" iyy="0.0169333" iyz="0.0" izz="0.0072"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_2.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_2.obj"/></geometry></collision>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96" upper="2.96" effort="176" velocity="1.75"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_3">
    <inertial><origin xyz="0.0 0.03 0.17" rpy="0 0 0"/><mass value="3.0"/>
      <inertia ixx="0.0427" ixy="0.0" ixz="-0.0005" iyy="0.0427" iyz="0.0" izz="0.0054"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_3.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_3.obj"/></geometry></collision>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09" upper="2.09" effort="176" velocity="1.31"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_4">
    <inertial><origin xyz="0.0 0.067 0.034" rpy="0 0 0"/><mass value="2.7"/>
      <inertia ixx="0.01143" ixy="0.0" ixz="0.0" iyy="0.01143" iyz="0.0" izz="0.00486"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_4.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_4.obj"/></geometry></collision>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.96" upper="2.96" effort="110" velocity="2.27"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_5">
    <inertial><origin xyz="0.0001 0.021 0.076" rpy="0 0 0"/><mass value="1.7"/>
      <inertia ixx="0.0184167" ixy="0.0" ixz="0.0" iyy="0.0184167" iyz="0.0" izz="0.002125"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_5.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_5.obj"/></geometry></collision>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="0 0 0.35" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.09" upper="2.09" effort="40" velocity="2.36"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_6">
    <inertial><origin xyz="0.0 0.0006 0.0004" rpy="0 0 0"/><mass value="1.8"/>
      <inertia ixx="0.007125" ixy="0.0" ixz="0.0" iyy="0.007125" iyz="0.0" izz="0.00225"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_6.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_6.obj"/></geometry></collision>
  </link>
  <joint name="joint_7" type="revolute">
    <parent link="link_6"/>
    <child link="link_7"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="40" velocity="2.36"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="link_7">
    <inertial><origin xyz="0.0 0.0 0.02" rpy="0 0 0"/><mass value="1.0"/>
      <inertia ixx="0.00373333" ixy="0.0" ixz="0.0" iyy="0.00373333" iyz="0.0" izz="0.0008"/></inertial>
    <visual><geometry><mesh filename="package://seven_joint_arm/meshes/link_7.stl"/></geometry></visual>
    <collision><geometry><mesh filename="package://seven_joint_arm/meshes/link_7.obj"/></geometry></collision>
  </link>
  <joint name="flange_joint" type="fixed">
    <parent link="link_7"/>
    <child link="flange"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
  </joint>
  <link name="flange">
    <inertial><origin xyz="0 0 0.02" rpy="0 0 0"/><mass value="0.3"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0001"/></inertial>
  </link>
  <transmission name="vendor_transmission_1"><type>transmission_interface/SimpleTransmission</type>
    <joint name="joint_1"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="vendor_motor_1"><mechanicalReduction>160</mechanicalReduction></actuator></transmission>
</robot>
