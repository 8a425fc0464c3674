<?xml version="1.0"?>
<robot name="orion5">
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
    <limit lower="-3.141593" upper="3.141593" effort="300" velocity="2.0"/>
  </joint>
  <link name="link2">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.000000 0.000000 0.053000" rpy="1.570796327 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="0.000000" upper="3.141593" effort="300" velocity="2.0"/>
  </joint>
  <link name="link3">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.170384 0.000000 0.000000" rpy="0.000000000 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="0.000000" upper="6.283185" effort="300" velocity="2.0"/>
  </joint>
  <link name="link4">
    <inertial><mass value="1.000"/><origin xyz="0 0 0"/><inertia ixx="0.00400" iyy="0.00400" izz="0.00400" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="-0.136307 -0.000000 0.000000" rpy="0.000000000 0 0.000000000"/><axis xyz="0 0 1"/>
    <limit lower="0.000000" upper="6.283185" effort="300" velocity="2.0"/>
  </joint>
  <link name="tool0">
    <inertial><mass value="0.100"/><origin xyz="0 0 0"/><inertia ixx="0.00040" iyy="0.00040" izz="0.00040" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><sphere radius="0.03"/></geometry></visual>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="link4"/><child link="tool0"/>
    <origin xyz="0.126000 0.000000 0.000000" rpy="0.000000000 0 0.000000000"/>
  </joint>
</robot>
