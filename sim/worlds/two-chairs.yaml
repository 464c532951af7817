# Two chairs (held out): MAP 5's lab and blue pedestal chair, with the same chair in red 2.6 m away.
# The segmenter masks both (it knows chairs, not which one): the goal views say which is meant.
name: Two chairs
scene: ../scenes/lab_two_chairs.xml
target: {body: target, prompt: blue chair}
target_pose: null
goal_distance_m: 1.2
starts: test
# The other chairs (bodies in the scene): lm-eval counts episodes that end in front of one.
others: [chair2]
