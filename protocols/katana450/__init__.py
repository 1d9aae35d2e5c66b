"""The Katana 450 motor bus as data: the EDS files both the driver and the emulator load.

They are package data, found through ``importlib.resources`` wherever the package is installed.
A wheel installs unpacked, so each is an ordinary file whose path canopen can open.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

_HERE = Path(str(resources.files(__name__)))

#: Object dictionary of the five joint controllers (nodes 1-5).
JOINT_EDS: Path = _HERE / "katana450-joint.eds"
#: Object dictionary of the gripper/tool node (node 6).
GRIPPER_EDS: Path = _HERE / "katana450-gripper.eds"


def eds_for_node(node_id: int) -> Path:
    """The EDS file describing node ``node_id`` (1-5 joints, 6 gripper)."""
    if 1 <= node_id <= 5:
        return JOINT_EDS
    if node_id == 6:
        return GRIPPER_EDS
    raise ValueError(f"the Katana 450 bus has nodes 1-6, not {node_id}")
