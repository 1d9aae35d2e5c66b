"""The emulated lab's hidden truth, on katanad's side: truth files and the physics built from them.

The emulators themselves (``katanad.drivers.emulator``) know nothing of katanad's kinematic
model; they are given an ``ArmPhysics`` and a ``PoseSource``, which this package makes.
"""
