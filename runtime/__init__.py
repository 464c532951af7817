"""Torch-free robot side of lastmeter: bundle loading, preprocessing, control loop, safety.

Nothing in this package may import torch, torchvision or transformers: the robot computer
installs ``pip install lastmeter`` without them.
"""
