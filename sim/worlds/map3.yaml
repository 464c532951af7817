# MAP 3: the training room with the chair moved elsewhere and turned.
name: MAP 3
scene: ../scenes/room.xml
target: {body: target, prompt: green chair}
# Moved to the west side of the room, seat facing south-east.
target_pose: [-0.6, 2.0, -1.0]
goal_distance_m: 1.2
starts: test
