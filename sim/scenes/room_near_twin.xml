<!-- Near twin (held out, evaluation only): MAP 1's room and green chair, with the same chair in
     grey 1.4 m beside it, facing the same way, as chairs stand in a row. -->
<mujoco model="lastmeter-room-near-twin">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="chair_grey" rgba="0.50 0.52 0.50 1"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.55 0.52 0.48" rgb2="0.42 0.40 0.37" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    <material name="wall_n" rgba="0.80 0.78 0.70 1"/>
    <material name="wall_s" rgba="0.62 0.70 0.78 1"/>
    <material name="wall_e" rgba="0.78 0.66 0.62 1"/>
    <material name="wall_w" rgba="0.70 0.76 0.64 1"/>
    <material name="chair_green" rgba="0.10 0.62 0.22 1"/>
    <material name="chair_leg" rgba="0.15 0.15 0.15 1"/>
    <material name="table" rgba="0.55 0.38 0.22 1"/>
    <material name="table_leg" rgba="0.30 0.30 0.32 1"/>
    <material name="red" rgba="0.80 0.15 0.12 1"/>
    <material name="blue" rgba="0.15 0.30 0.80 1"/>
    <material name="yellow" rgba="0.90 0.80 0.15 1"/>
    <material name="tag" rgba="0.05 0.05 0.05 1"/>
  </asset>
  <worldbody>
    <light pos="0 0 3.0" dir="0 0 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="floor"/>
    <geom name="wall_n" type="box" pos="4 0 1.2" size="0.05 4 1.2" material="wall_n"/>
    <geom name="wall_s" type="box" pos="-4 0 1.2" size="0.05 4 1.2" material="wall_s"/>
    <geom name="wall_e" type="box" pos="0 -4 1.2" size="4 0.05 1.2" material="wall_e"/>
    <geom name="wall_w" type="box" pos="0 4 1.2" size="4 0.05 1.2" material="wall_w"/>
    <geom name="tag_n" type="box" pos="3.94 1.0 1.0" size="0.01 0.25 0.25" material="tag"/>
    <geom name="tag_w" type="box" pos="-1.0 3.94 1.0" size="0.25 0.01 0.25" material="tag"/>

    <!-- The target: a green chair at (1.5, 0) whose seat faces -x, toward the room's centre. -->
    <body name="target" pos="1.5 0 0" euler="0 0 180">
      <geom name="chair_seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" material="chair_green"/>
      <geom name="chair_back" type="box" pos="-0.20 0 0.75" size="0.03 0.22 0.28" material="chair_green"/>
      <geom name="chair_leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair_leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair_leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair_leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
    </body>

    <body name="chair2" pos="1.5 -1.4 0" euler="0 0 180">
      <geom name="chair2_seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" material="chair_grey"/>
      <geom name="chair2_back" type="box" pos="-0.20 0 0.75" size="0.03 0.22 0.28" material="chair_grey"/>
      <geom name="chair2_leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair2_leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair2_leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair2_leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
    </body>
    <body name="table1" pos="1.4 2.2 0">
      <geom type="box" pos="0 0 0.74" size="0.7 0.4 0.03" material="table"/>
      <geom type="box" pos="0.62 0.32 0.36" size="0.03 0.03 0.36" material="table_leg"/>
      <geom type="box" pos="-0.62 0.32 0.36" size="0.03 0.03 0.36" material="table_leg"/>
      <geom type="box" pos="0.62 -0.32 0.36" size="0.03 0.03 0.36" material="table_leg"/>
      <geom type="box" pos="-0.62 -0.32 0.36" size="0.03 0.03 0.36" material="table_leg"/>
    </body>
    <body name="table2" pos="-1.8 -2.3 0">
      <geom type="box" pos="0 0 0.74" size="0.4 0.8 0.03" material="table"/>
      <geom type="box" pos="0.32 0.72 0.36" size="0.03 0.03 0.36" material="table_leg"/>
      <geom type="box" pos="-0.32 0.72 0.36" size="0.03 0.03 0.36" material="table_leg"/>
      <geom type="box" pos="0.32 -0.72 0.36" size="0.03 0.03 0.36" material="table_leg"/>
      <geom type="box" pos="-0.32 -0.72 0.36" size="0.03 0.03 0.36" material="table_leg"/>
    </body>
    <geom name="bin" type="cylinder" pos="2.6 -1.6 0.3" size="0.2 0.3" material="red"/>
    <geom name="box_blue" type="box" pos="-2.5 1.8 0.25" size="0.25 0.25 0.25" material="blue"/>
    <geom name="hanger" type="cylinder" pos="0.8 -2.4 0.9" size="0.03 0.9" material="yellow"/>
    <geom name="hanger_top" type="box" pos="0.8 -2.4 1.8" size="0.3 0.03 0.03" material="yellow"/>
    <body name="robot" mocap="true" pos="0 0 0">
    </body>
  </worldbody>
</mujoco>
