"""The arm as katanad sees it: model joint angles and the 23-parameter model, over any bus."""

from katanad.arm.interface import Arm, JointState, StoredModel

#: The name the campaign runner and the service annotate the arm with (the interface).
KatanaArm = Arm

__all__ = ["Arm", "JointState", "KatanaArm", "StoredModel"]
