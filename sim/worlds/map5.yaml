# MAP 5 (fair, as in the thesis): a different chair in a novel environment. The blue chair of
# another shape in a lab that no training world uses, at a pose no training world fixes.
name: MAP 5
scene: ../scenes/lab.xml
target: {body: target, prompt: blue chair}
target_pose: null
goal_distance_m: 1.2
starts: test
