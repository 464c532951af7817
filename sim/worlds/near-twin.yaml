# Near twin (held out): MAP 1's room and green chair, the same chair in grey 1.4 m beside it facing
# the same way (chairs in a row); from many starts both are in one view.
name: Near twin
scene: ../scenes/room_near_twin.xml
target: {body: target, prompt: green chair}
target_pose: null
goal_distance_m: 1.2
starts: test
# The other chairs (bodies in the scene): lm-eval counts episodes that end in front of one.
others: [chair2]
