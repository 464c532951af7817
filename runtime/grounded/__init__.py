"""Grounded SAM2 on the robot, torch-free: a text-prompted detector, SAM2, and the object-centric
features between them (``features``), stepped by ``policy.GroundedPolicy`` like any bundle."""
