<?xml version="1.0"?>
<robot name="sawyer">
  <link name="base_link">
    <inertial><mass value="4.000"/><origin xyz="0 0 0"/><inertia ixx="0.01600" iyy="0.01600" izz="0.01600" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <link name="link1">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.050300" upper="3.050300" effort="300" velocity="2.0"/>
  </joint>
  <link name="link2">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.081000 0.000000 0.317000" rpy="-1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="-3.809500" upper="2.273600" effort="300" velocity="2.0"/>
  </joint>
  <link name="link3">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.000000 0.000000 0.192500" rpy="-1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="-3.042600" upper="3.042600" effort="300" velocity="2.0"/>
  </joint>
  <link name="link4">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.000000 0.000000 0.400000" rpy="-1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="-3.043900" upper="3.043900" effort="300" velocity="2.0"/>
  </joint>
  <link name="link5">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.000000 0.000000 0.168500" rpy="-1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="-2.976100" upper="2.976100" effort="300" velocity="2.0"/>
  </joint>
  <link name="link6">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0.000000 0.000000 0.400000" rpy="-1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="-2.976100" upper="2.976100" effort="300" velocity="2.0"/>
  </joint>
  <link name="link7">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0.000000 0.000000 0.136300" rpy="-1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="-4.712400" upper="4.712400" effort="300" velocity="2.0"/>
  </joint>
  <link name="tool0">
    <inertial><mass value="0.100"/><origin xyz="0 0 0"/><inertia ixx="0.00040" iyy="0.00040" izz="0.00040" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="link7"/><child link="tool0"/>
    <origin xyz="0.000000 0.000000 0.133750" rpy="0.000000000 0 0.000000000"/>
  </joint>
</robot>
