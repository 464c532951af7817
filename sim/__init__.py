"""The mock robot: a real part of lastmeter (``lm-mock-robot``), not a test helper.

It renders the four views from a planar pose with MuJoCo, integrates the velocity commands it
receives over Zenoh, stops by itself when a command's TTL runs out, and injects faults on
request so that every path of the safety supervisor can be exercised.
"""
