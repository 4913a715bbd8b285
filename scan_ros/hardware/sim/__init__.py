"""The simulated rig: one physical world behind every simulated device (see world.py)."""
