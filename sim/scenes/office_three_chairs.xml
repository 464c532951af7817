<!-- Three chairs (held out, evaluation only): MAP 4's office and green chair, with a red twin
     1.5 m beside it and a blue pedestal chair behind the goal pose (in the goal's back view). -->
<mujoco model="lastmeter-office-three-chairs">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.32 0.30 0.26" diffuse="0.45 0.42 0.36" specular="0 0 0"/>
  </visual>
  <asset>
    <material name="chair_red" rgba="0.75 0.15 0.12 1"/>
    <material name="chair_blue" rgba="0.12 0.25 0.85 1"/>
    <texture name="carpet" type="2d" builtin="checker" rgb1="0.30 0.33 0.40" rgb2="0.26 0.29 0.35" width="256" height="256"/>
    <material name="carpet" texture="carpet" texrepeat="14 14"/>
    <material name="wall_a" rgba="0.92 0.90 0.82 1"/>
    <material name="wall_b" rgba="0.55 0.60 0.52 1"/>
    <material name="wall_c" rgba="0.85 0.78 0.60 1"/>
    <material name="wall_d" rgba="0.62 0.55 0.65 1"/>
    <material name="chair_green" rgba="0.10 0.62 0.22 1"/>
    <material name="chair_leg" rgba="0.15 0.15 0.15 1"/>
    <material name="desk" rgba="0.85 0.85 0.82 1"/>
    <material name="metal" rgba="0.45 0.45 0.48 1"/>
    <material name="shelf" rgba="0.40 0.26 0.16 1"/>
    <material name="plant" rgba="0.25 0.45 0.20 1"/>
    <material name="orange" rgba="0.90 0.45 0.10 1"/>
  </asset>
  <worldbody>
    <light pos="1 1 2.8" dir="0 0 -1" diffuse="0.55 0.50 0.40" castshadow="false"/>
    <geom name="floor" type="plane" size="3.5 3 0.1" material="carpet"/>
    <geom name="wall_n" type="box" pos="3.5 0 1.3" size="0.05 3 1.3" material="wall_a"/>
    <geom name="wall_s" type="box" pos="-3.5 0 1.3" size="0.05 3 1.3" material="wall_b"/>
    <geom name="wall_e" type="box" pos="0 -3 1.3" size="3.5 0.05 1.3" material="wall_c"/>
    <geom name="wall_w" type="box" pos="0 3 1.3" size="3.5 0.05 1.3" material="wall_d"/>
    <geom name="window" type="box" pos="3.44 -1.0 1.5" size="0.01 0.8 0.5" rgba="0.75 0.85 0.95 1"/>

    <!-- The target: the green chair near the south-east corner, seat facing +y. -->
    <body name="target" pos="-1.5 -1.6 0" euler="0 0 90">
      <geom name="chair_seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" material="chair_green"/>
      <geom name="chair_back" type="box" pos="-0.20 0 0.75" size="0.03 0.22 0.28" material="chair_green"/>
      <geom name="chair_leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair_leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair_leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair_leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
    </body>

    <body name="chair2" pos="0.0 -1.8 0" euler="0 0 75">
      <geom name="chair2_seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" material="chair_red"/>
      <geom name="chair2_back" type="box" pos="-0.20 0 0.75" size="0.03 0.22 0.28" material="chair_red"/>
      <geom name="chair2_leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair2_leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair2_leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" material="chair_leg"/>
      <geom name="chair2_leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" material="chair_leg"/>
    </body>
    <body name="chair3" pos="-1.2 1.6 0" euler="0 0 -120">
      <geom name="chair3_seat" type="cylinder" pos="0 0 0.48" size="0.24 0.025" material="chair_blue"/>
      <geom name="chair3_back1" type="box" pos="-0.21 0.12 0.82" size="0.025 0.03 0.32" material="chair_blue"/>
      <geom name="chair3_back2" type="box" pos="-0.21 -0.12 0.82" size="0.025 0.03 0.32" material="chair_blue"/>
      <geom name="chair3_back_top" type="box" pos="-0.21 0 1.12" size="0.025 0.2 0.05" material="chair_blue"/>
      <geom name="chair3_post" type="cylinder" pos="0 0 0.24" size="0.035 0.24" material="chair_leg"/>
      <geom name="chair3_base" type="cylinder" pos="0 0 0.02" size="0.26 0.02" material="chair_leg"/>
    </body>
    <body name="desk1" pos="1.8 1.8 0">
      <geom type="box" pos="0 0 0.72" size="0.8 0.45 0.025" material="desk"/>
      <geom type="box" pos="0.75 0 0.36" size="0.02 0.4 0.36" material="metal"/>
      <geom type="box" pos="-0.75 0 0.36" size="0.02 0.4 0.36" material="metal"/>
    </body>
    <geom name="shelf" type="box" pos="-3.2 1.2 0.9" size="0.25 0.9 0.9" material="shelf"/>
    <geom name="plant_pot" type="cylinder" pos="2.9 -2.5 0.2" size="0.18 0.2" material="orange"/>
    <geom name="plant" type="ellipsoid" pos="2.9 -2.5 0.75" size="0.3 0.3 0.45" material="plant"/>
    <geom name="cabinet" type="box" pos="0.6 -2.7 0.5" size="0.5 0.25 0.5" material="metal"/>

    <body name="robot" mocap="true" pos="0 0 0">
    </body>
  </worldbody>
</mujoco>
