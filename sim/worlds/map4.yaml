# MAP 4: a different room (office) with different lighting and layout.
name: MAP 4
scene: ../scenes/office.xml
target: {body: target, prompt: green chair}
target_pose: null
goal_distance_m: 1.2
starts: test
