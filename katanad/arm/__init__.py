"""The arm as katanad sees it: model joint angles and the 23-parameter model, over any bus."""

from katanad.arm.interface import Arm, JointState, StoredModel

__all__ = ["Arm", "JointState", "StoredModel"]
