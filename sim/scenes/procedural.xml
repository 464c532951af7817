<!-- The randomised training worlds' scene (sim/procedural.py): one room whose walls, floor,
     lights, chair and distractors sim.procedural.RandomWorld moves, resizes, recolours or hides
     (geom group 5) per seed. Never an evaluation world: MAPs 2-5 use their own scenes. -->
<mujoco model="lastmeter-procedural">
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.78 0.78 0.78" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="8 8" rgba="0.55 0.52 0.48 1"/>
  </asset>
  <worldbody>
    <light name="light0" pos="0 0 3.0" dir="0 0 -1" diffuse="0.6 0.6 0.6" castshadow="false"/>
    <light name="light1" pos="1 1 3.0" dir="0 0 -1" diffuse="0.2 0.2 0.2" castshadow="false"/>
    <geom name="floor" type="plane" size="6 6 0.1" material="floor"/>
    <geom name="wall_n" type="box" pos="4 0 1.2" size="0.05 4 1.2" rgba="0.8 0.78 0.7 1"/>
    <geom name="wall_s" type="box" pos="-4 0 1.2" size="0.05 4 1.2" rgba="0.62 0.7 0.78 1"/>
    <geom name="wall_e" type="box" pos="0 -4 1.2" size="4 0.05 1.2" rgba="0.78 0.66 0.62 1"/>
    <geom name="wall_w" type="box" pos="0 4 1.2" size="4 0.05 1.2" rgba="0.7 0.76 0.64 1"/>

    <body name="target" pos="1.5 0 0">
      <geom name="seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" rgba="0.1 0.6 0.2 1"/>
      <geom name="back" type="box" pos="-0.2 0 0.75" size="0.03 0.22 0.28" rgba="0.1 0.6 0.2 1"/>
      <geom name="leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1"/>
      <geom name="leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1"/>
      <geom name="leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1"/>
      <geom name="leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1"/>
      <geom name="pedestal" type="cylinder" pos="0 0 0.22" size="0.04 0.2" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="foot" type="cylinder" pos="0 0 0.02" size="0.25 0.02" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="arm1" type="box" pos="0 0.22 0.62" size="0.18 0.02 0.02" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="arm2" type="box" pos="0 -0.22 0.62" size="0.18 0.02 0.02" rgba="0.1 0.6 0.2 1" group="5"/>
    </body>

    <!-- Other chairs (sim.procedural.RandomWorld._sample_other_chairs): chairs of the same family
         in other colours, at random places, so that the segmenter learns every chair as a chair and
         the head's rollouts follow the goal's one among them. Hidden unless a seed places them. -->
    <body name="other_chair1" pos="-1.5 -1 0">
      <geom name="o1_seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="o1_back" type="box" pos="-0.2 0 0.75" size="0.03 0.22 0.28" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="o1_leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o1_leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o1_leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o1_leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o1_pedestal" type="cylinder" pos="0 0 0.22" size="0.04 0.2" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o1_foot" type="cylinder" pos="0 0 0.02" size="0.25 0.02" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o1_arm1" type="box" pos="0 0.22 0.62" size="0.18 0.02 0.02" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="o1_arm2" type="box" pos="0 -0.22 0.62" size="0.18 0.02 0.02" rgba="0.1 0.6 0.2 1" group="5"/>
    </body>
    <body name="other_chair2" pos="-3.0 -1 0">
      <geom name="o2_seat" type="box" pos="0 0 0.45" size="0.22 0.22 0.03" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="o2_back" type="box" pos="-0.2 0 0.75" size="0.03 0.22 0.28" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="o2_leg1" type="cylinder" pos="0.18 0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o2_leg2" type="cylinder" pos="0.18 -0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o2_leg3" type="cylinder" pos="-0.18 0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o2_leg4" type="cylinder" pos="-0.18 -0.18 0.21" size="0.02 0.21" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o2_pedestal" type="cylinder" pos="0 0 0.22" size="0.04 0.2" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o2_foot" type="cylinder" pos="0 0 0.02" size="0.25 0.02" rgba="0.15 0.15 0.15 1" group="5"/>
      <geom name="o2_arm1" type="box" pos="0 0.22 0.62" size="0.18 0.02 0.02" rgba="0.1 0.6 0.2 1" group="5"/>
      <geom name="o2_arm2" type="box" pos="0 -0.22 0.62" size="0.18 0.02 0.02" rgba="0.1 0.6 0.2 1" group="5"/>
    </body>

    <body name="distractor0" pos="2 2 0"><geom name="d0_top" type="box" pos="0 0 0.74" size="0.6 0.4 0.03"/>
      <geom name="d0_base" type="box" pos="0 0 0.36" size="0.5 0.3 0.36"/></body>
    <body name="distractor1" pos="-2 2 0"><geom name="d1_top" type="box" pos="0 0 0.74" size="0.6 0.4 0.03"/>
      <geom name="d1_base" type="box" pos="0 0 0.36" size="0.5 0.3 0.36"/></body>
    <body name="distractor2" pos="2 -2 0"><geom name="d2" type="box" pos="0 0 0.25" size="0.25 0.25 0.25"/></body>
    <body name="distractor3" pos="-2 -2 0"><geom name="d3" type="cylinder" pos="0 0 0.3" size="0.2 0.3"/></body>
    <body name="distractor4" pos="0 -3 0"><geom name="d4" type="box" pos="0 0 0.5" size="0.3 0.2 0.5"/></body>
    <body name="distractor5" pos="0 3 0"><geom name="d5" type="cylinder" pos="0 0 0.9" size="0.04 0.9"/></body>
    <!-- Hard negatives (sim.procedural.RandomWorld._sample_clutter): a potted plant, a shelf,
         and boards on the walls, so that the segmenter learns that a wall cut by a board, foliage
         or a box in the chair's colour is not a chair. -->
    <body name="distractor6" pos="-3 0 0"><geom name="d6_base" type="cylinder" pos="0 0 0.18" size="0.16 0.18"/>
      <geom name="d6_top" type="ellipsoid" pos="0 0 0.65" size="0.28 0.28 0.4"/></body>
    <body name="distractor7" pos="3 0 0"><geom name="d7" type="box" pos="0 0 0.9" size="0.2 0.6 0.9"/></body>
    <geom name="board0" type="box" pos="0 3.9 1.3" size="0.8 0.01 0.5" group="5"/>
    <geom name="board1" type="box" pos="0 -3.9 1.3" size="0.8 0.01 0.5" group="5"/>
    <geom name="board2" type="box" pos="3.9 0 1.3" size="0.01 0.8 0.5" group="5"/>

    <body name="robot" mocap="true" pos="0 0 0">
    </body>
  </worldbody>
</mujoco>
