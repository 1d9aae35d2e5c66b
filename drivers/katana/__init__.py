"""The Katana 450 motor-bus client (CANopen over python-can); see ``drivers.katana.arm``."""

from .arm import ArmSettings, BusConfig, JointState, KatanaArm, StoredModel

__all__ = ["ArmSettings", "BusConfig", "JointState", "KatanaArm", "StoredModel"]
