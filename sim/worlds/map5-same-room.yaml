# MAP 5: the training room with a blue chair of another shape instead of the green one.
name: MAP 5
scene: ../scenes/room_blue_chair.xml
target: {body: target, prompt: blue chair}
target_pose: null
goal_distance_m: 1.2
starts: test
