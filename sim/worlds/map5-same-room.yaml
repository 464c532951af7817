# MAP 5 (same room): the training room with a blue chair of another shape where MAP 1's green chair
# stands. Not the thesis' MAP 5 (a new chair in a new room: map5.yaml); kept to compare with earlier results.
name: MAP 5 (same room)
scene: ../scenes/room_blue_chair.xml
target: {body: target, prompt: blue chair}
target_pose: null
goal_distance_m: 1.2
starts: test
