# MAP 2: the training room, new starts (the thesis' test grid).
name: MAP 2
scene: ../scenes/room.xml
target: {body: target, prompt: green chair}
target_pose: null
goal_distance_m: 1.2
starts: test
