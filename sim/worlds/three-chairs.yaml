# Three chairs (held out): MAP 4's office and green chair, a red twin of it 1.5 m to its side and a
# blue pedestal chair behind the goal pose, where the goal's back view sees it.
name: Three chairs
scene: ../scenes/office_three_chairs.xml
target: {body: target, prompt: green chair}
target_pose: null
goal_distance_m: 1.2
starts: test
# The other chairs (bodies in the scene): lm-eval counts episodes that end in front of one.
others: [chair2, chair3]
