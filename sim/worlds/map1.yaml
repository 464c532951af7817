# MAP 1: the training room with the green chair; demonstrations start from the thesis' training grid.
name: MAP 1
scene: ../scenes/room.xml
# The target object: its body in the scene, and the prompt that names it.
target: {body: target, prompt: green chair}
# Where the target stands (x m, y m, yaw rad; its seat faces along yaw). Empty = as in the scene.
target_pose: null
# The goal pose: this far (m) from the target's centre, in front of its seat, facing it.
goal_distance_m: 1.2
# Which start grid lm-collect / lm-eval use by default: train or test.
starts: train
