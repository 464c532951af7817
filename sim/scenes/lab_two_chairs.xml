<!-- Two chairs (held out, evaluation only): MAP 5's lab and blue pedestal chair, with its twin in
     red 2.6 m away, turned another way: the goal views, not the category, say which is meant. The renderer adds the robot's cameras
     (sim/rig.py); the scene needs only the mocap body "robot". -->
<mujoco model="lastmeter-lab-two-chairs">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.38 0.38 0.40" diffuse="0.45 0.45 0.42" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.40 0.45 0.50" rgb2="0.33 0.37 0.42" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="12 12"/>
    <material name="wall_a" rgba="0.90 0.90 0.88 1"/>
    <material name="wall_b" rgba="0.35 0.62 0.62 1"/>
    <material name="chair_blue" rgba="0.12 0.25 0.85 1"/>
    <material name="chair_red" rgba="0.78 0.16 0.14 1"/>
    <material name="chair_leg" rgba="0.15 0.15 0.15 1"/>
    <material name="bench" rgba="0.75 0.75 0.72 1"/>
    <material name="steel" rgba="0.50 0.52 0.55 1"/>
    <material name="shelf" rgba="0.55 0.35 0.25 1"/>
    <material name="board" rgba="0.97 0.97 0.97 1"/>
    <material name="plant" rgba="0.20 0.50 0.20 1"/>
    <material name="crate" rgba="0.85 0.55 0.15 1"/>
  </asset>
  <worldbody>
    <light pos="-1 0 2.8" dir="0 0 -1" diffuse="0.55 0.52 0.45" castshadow="false"/>
    <light pos="1.5 1 2.8" dir="0 0 -1" diffuse="0.30 0.30 0.35" castshadow="false"/>
    <geom name="floor" type="plane" size="3.2 2.8 0.1" material="floor"/>
    <geom name="wall_n" type="box" pos="3.2 0 1.3" size="0.05 2.8 1.3" material="wall_a"/>
    <geom name="wall_s" type="box" pos="-3.2 0 1.3" size="0.05 2.8 1.3" material="wall_b"/>
    <geom name="wall_e" type="box" pos="0 -2.8 1.3" size="3.2 0.05 1.3" material="wall_a"/>
    <geom name="wall_w" type="box" pos="0 2.8 1.3" size="3.2 0.05 1.3" material="wall_b"/>
    <geom name="whiteboard" type="box" pos="0.8 2.74 1.3" size="0.9 0.01 0.5" material="board"/>

    <!-- The target: the blue chair at (-0.9, -0.6), seat facing north-east (yaw 0.9 rad). -->
    <body name="target" pos="-0.9 -0.6 0" euler="0 0 51.57">
      <geom name="chair_seat" type="cylinder" pos="0 0 0.48" size="0.24 0.025" material="chair_blue"/>
      <geom name="chair_back1" type="box" pos="-0.21 0.12 0.82" size="0.025 0.03 0.32" material="chair_blue"/>
      <geom name="chair_back2" type="box" pos="-0.21 -0.12 0.82" size="0.025 0.03 0.32" material="chair_blue"/>
      <geom name="chair_back_top" type="box" pos="-0.21 0 1.12" size="0.025 0.2 0.05" material="chair_blue"/>
      <geom name="chair_post" type="cylinder" pos="0 0 0.24" size="0.035 0.24" material="chair_leg"/>
      <geom name="chair_base" type="cylinder" pos="0 0 0.02" size="0.26 0.02" material="chair_leg"/>
    </body>

    <!-- The distractor: the same chair in red at (1.6, -1.3), 2.6 m from the target, seat facing west. -->
    <body name="chair2" pos="1.6 -1.3 0" euler="0 0 160">
      <geom name="chair2_seat" type="cylinder" pos="0 0 0.48" size="0.24 0.025" material="chair_red"/>
      <geom name="chair2_back1" type="box" pos="-0.21 0.12 0.82" size="0.025 0.03 0.32" material="chair_red"/>
      <geom name="chair2_back2" type="box" pos="-0.21 -0.12 0.82" size="0.025 0.03 0.32" material="chair_red"/>
      <geom name="chair2_back_top" type="box" pos="-0.21 0 1.12" size="0.025 0.2 0.05" material="chair_red"/>
      <geom name="chair2_post" type="cylinder" pos="0 0 0.24" size="0.035 0.24" material="chair_leg"/>
      <geom name="chair2_base" type="cylinder" pos="0 0 0.02" size="0.26 0.02" material="chair_leg"/>
    </body>

    <body name="bench" pos="2.0 -2.4 0">
      <geom type="box" pos="0 0 0.9" size="1.0 0.35 0.03" material="bench"/>
      <geom type="box" pos="0.9 0 0.45" size="0.04 0.3 0.45" material="steel"/>
      <geom type="box" pos="-0.9 0 0.45" size="0.04 0.3 0.45" material="steel"/>
      <geom type="box" pos="0.3 0.1 1.05" size="0.15 0.12 0.12" material="steel"/>
    </body>
    <geom name="shelf" type="box" pos="2.95 1.3 0.95" size="0.2 0.8 0.95" material="shelf"/>
    <geom name="crate1" type="box" pos="-2.75 -2.3 0.2" size="0.25 0.3 0.2" material="crate"/>
    <geom name="crate2" type="box" pos="-2.75 -2.3 0.55" size="0.18 0.2 0.15" material="crate"/>
    <geom name="plant_pot" type="cylinder" pos="-2.8 2.35 0.18" size="0.16 0.18" material="steel"/>
    <geom name="plant" type="ellipsoid" pos="-2.8 2.35 0.65" size="0.28 0.28 0.4" material="plant"/>
    <geom name="lamp" type="cylinder" pos="2.7 -0.9 0.8" size="0.02 0.8" material="steel"/>
    <geom name="lamp_top" type="cylinder" pos="2.7 -0.9 1.6" size="0.15 0.08" material="board"/>

    <body name="robot" mocap="true" pos="0 0 0">
    </body>
  </worldbody>
</mujoco>
