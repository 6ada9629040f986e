<?xml version="1.0"?>
<!-- A 1-joint arm for the tests: a link swinging about y (a vertical plane under gravity along -z). -->
<robot name="one_joint_arm">
  <link name="base"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/>
    <child link="arm"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="60" velocity="2.0"/>
  </joint>
  <link name="arm">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0277" iyz="0" izz="0.0277"/>
    </inertial>
    <visual><geometry><mesh filename="meshes/arm.dae"/></geometry></visual>
  </link>
</robot>
