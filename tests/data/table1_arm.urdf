<?xml version="1.0"?>
<!-- The Table 1 arm (DESIGN §1) as a rigid URDF: joint axes along z, links along x.
     l1 = 0.4 m; link 1: 5 kg, centre of mass 0.2 m, 1.61 kg m² about it; link 2: 2.5 kg,
     centre of mass 0.2 m, 0.32 kg m² (Mr1 = 2.21, Mr2 = 0.42, R = 0.2 kg m²). Welded with
     base rpy = (pi/2, 0, 0) the arm moves in the world's vertical x-z plane. -->
<robot name="table1_arm">
  <link name="base"/>
  <joint name="joint_1" type="continuous">
    <parent link="base"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="link_1">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="1.61" ixy="0" ixz="0" iyy="1.61" iyz="0" izz="1.61"/>
    </inertial>
  </link>
  <joint name="joint_2" type="continuous">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.4 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>
  <link name="link_2">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.32" ixy="0" ixz="0" iyy="0.32" iyz="0" izz="0.32"/>
    </inertial>
  </link>
</robot>
