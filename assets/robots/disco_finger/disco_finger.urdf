<?xml version="1.0" ?>
<!-- DISCO-like tactile finger on a 6-DOF floating base.
     Frame of "finger": origin at the tip apex (the action reference point), +z from the tip towards the mount.
     Geometry (radius 12.5 mm): sensing hemisphere tip (z 0 - 12.5 mm) and sensing cylinder (12.5 - 82.5 mm),
     then a non-sensing mount (82.5 - 112.5 mm, closed by the capsule's upper cap). One capsule collides;
     which part a contact is on is decided by its height along the axis (tandem3d_ms.agents.disco_finger). -->
<robot name="disco_finger">
  <link name="root">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="dof_x">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="dof_y">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="dof_z">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="dof_roll">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <link name="dof_pitch">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
  <joint name="x_axis_joint" type="prismatic">
    <parent link="root"/>
    <child link="dof_x"/>
    <axis xyz="1 0 0"/>
    <limit effort="0" lower="-10" upper="10" velocity="100"/>
  </joint>
  <joint name="y_axis_joint" type="prismatic">
    <parent link="dof_x"/>
    <child link="dof_y"/>
    <axis xyz="0 1 0"/>
    <limit effort="0" lower="-10" upper="10" velocity="100"/>
  </joint>
  <joint name="z_axis_joint" type="prismatic">
    <parent link="dof_y"/>
    <child link="dof_z"/>
    <axis xyz="0 0 1"/>
    <limit effort="0" lower="-10" upper="10" velocity="100"/>
  </joint>
  <joint name="x_rot_joint" type="revolute">
    <parent link="dof_z"/>
    <child link="dof_roll"/>
    <axis xyz="1 0 0"/>
    <limit effort="0" lower="-10" upper="10" velocity="100"/>
  </joint>
  <joint name="y_rot_joint" type="revolute">
    <parent link="dof_roll"/>
    <child link="dof_pitch"/>
    <axis xyz="0 1 0"/>
    <limit effort="0" lower="-10" upper="10" velocity="100"/>
  </joint>
  <joint name="z_rot_joint" type="revolute">
    <parent link="dof_pitch"/>
    <child link="finger"/>
    <axis xyz="0 0 1"/>
    <limit effort="0" lower="-10" upper="10" velocity="100"/>
  </joint>
  <material name="sensing"><color rgba="0.95 0.55 0.10 1"/></material>
  <material name="mount"><color rgba="0.25 0.25 0.28 1"/></material>
  <link name="finger">
    <visual><origin xyz="0 0 0.0125"/><geometry><sphere radius="0.0125"/></geometry><material name="sensing"/></visual>
    <visual><origin xyz="0 0 0.0475"/><geometry><cylinder radius="0.0125" length="0.070"/></geometry><material name="sensing"/></visual>
    <visual><origin xyz="0 0 0.0975"/><geometry><cylinder radius="0.0126" length="0.030"/></geometry><material name="mount"/></visual>
    <visual><origin xyz="0 0 0.1125"/><geometry><sphere radius="0.0126"/></geometry><material name="mount"/></visual>
    <collision><origin xyz="0 0 0.0625"/><geometry><capsule radius="0.0125" length="0.100"/></geometry></collision>
    <!-- The tip's hemisphere again, as a sphere: PhysX's capsule-mesh contacts miss some triangles under the
         capsule's cap (on the sugar box top it reported nothing until the tip was 3 mm deep), its sphere-mesh
         contacts do not.  The sphere lies inside the capsule, so the finger's shape is unchanged. -->
    <collision><origin xyz="0 0 0.0125"/><geometry><sphere radius="0.0125"/></geometry></collision>
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-5"/></inertial>
  </link>
</robot>
