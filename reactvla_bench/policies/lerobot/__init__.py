"""The ``lerobot`` policy: a LeRobot checkpoint (SmolVLA, ACT, Diffusion, ...) as it is.

LeRobot is imported only when the policy is built, on the side that serves it (its own
Python environment; see the README's "LeRobot checkpoints").
"""
