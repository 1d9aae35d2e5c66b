"""The CANopen link to the arm's six nodes: the network and the callbacks that watch it
(heartbeats, EMCY, TPDOs), booting the nodes, the typed faults, and SYNC rounds.

Threads: the callbacks run on canopen's notifier thread and touch shared state only under
``_lock``. A SYNC round (RPDOs, one SYNC, the TPDOs answering it) holds ``round_lock`` from its
first frame to its last sample, so two threads' rounds never interleave: each round's samples are
its own, and a batch of controlwords is applied by the SYNC that follows it, not by another's.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from functools import partial

import can
import canopen
import numpy as np
from canopen.emcy import EmcyError
from canopen.nmt import NMT_COMMANDS, NMT_STATES
from canopen.pdo import PdoMap
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from numpy.typing import NDArray

from ..arrays import IntArray
from . import cia402 as od
from .cia402 import ALL_NODES, JOINT_NODES, Status
from .config import ArmSettings, BusConfig
from .dictionary import object_dictionary
from .encoding import COUNTS_PER_DEG
from .errors import BootError, BusError, EmergencyError, FollowingError, NodeLostError
from .sdo import KatanaNode

PRODUCT_CODE = 450
_STATE_CODES = {name: code for code, name in NMT_STATES.items()}
_BOOT_UP = _STATE_CODES["INITIALISING"]  # a boot-up message is a heartbeat of state 0
_OPERATIONAL = _STATE_CODES["OPERATIONAL"]
# OSError: a socketcand bus whose TCP link dies raises BrokenPipeError from send().
SDO_ERRORS = (SdoAbortedError, SdoCommunicationError, can.CanError, OSError)
# python-can's socketcand client logs a traceback (ERROR) when its socket dies, canopen every SDO
# retry (WARNING). With no logging configured, Python's last-resort handler would print them on
# the user's terminal; the driver reports those faults itself, as typed errors. An application
# that configures logging still gets them: a NullHandler does not stop propagation.
for _library in ("can", "canopen"):
    logging.getLogger(_library).addHandler(logging.NullHandler())


@dataclass(frozen=True)
class JointSample:
    """All five joints sampled on one SYNC."""

    counts: IntArray  # (5,) encoder counts as the nodes report them
    status: NDArray[np.uint16]  # (5,) CiA 402 statuswords

    @property
    def target_reached(self) -> bool:
        return bool(np.all(self.status & Status.TARGET_REACHED))


@dataclass(frozen=True)
class NodeIdentity:
    """A node's identity object 0x1018 as it answered at boot, and the revision its EDS
    describes (the object map katanad drives it by)."""

    vendor: int
    product: int
    revision: int
    serial: int
    eds_revision: int

    @property
    def problem(self) -> str | None:
        """Why katanad's object map may not be this node's firmware's, if it may not be."""
        if self.revision == self.eds_revision:
            return None
        return (
            f"revision 0x{self.revision:08X}, but its EDS describes 0x{self.eds_revision:08X}: "
            "katanad's object map may not be this firmware's"
        )


@dataclass
class _Sample:
    position: int
    status: int


class NodeLink:
    """The network of one arm. ``connect()`` opens the bus, ``boot()`` brings the nodes up (no
    drive is enabled), ``close()`` ends the bus threads."""

    def __init__(self, bus: BusConfig, settings: ArmSettings) -> None:
        self.bus = bus
        self.settings = settings
        self._network = canopen.Network()
        self._network.NOTIFIER_CYCLE = 0.05  # so close() never waits long for the notifier
        self._lock = threading.Condition()
        self.round_lock = threading.RLock()
        self._heartbeat_at: dict[int, float] = {}
        self._nmt_state: dict[int, int] = {}
        self._booted: set[int] = set()
        self._referenced: set[int] = set()
        self._emcy: list[tuple[int, EmcyError]] = []
        self._round: dict[int, _Sample] | None = None  # the SYNC round in flight, if any
        #: The bus timestamp (``time.time()``) of the newest frame the notifier delivered.
        self._newest_frame_sent = 0.0
        #: Since when (``time.monotonic()``) checks have found the notifier behind, if they do.
        self._behind_since: float | None = None
        self.connected = False
        self.nodes: dict[int, canopen.RemoteNode] = {}
        #: Each node's identity, read by ``boot()``.
        self.identity: dict[int, NodeIdentity] = {}
        for node_id in ALL_NODES:
            node = KatanaNode(node_id, object_dictionary(node_id))
            self._network.add_node(node)
            node.sdo.MAX_RETRIES = 3  # a lost frame costs one response timeout, not the call
            node.nmt.add_heartbeat_callback(partial(self._on_heartbeat, node_id))
            node.emcy.add_callback(partial(self._on_emcy, node_id))
            self.nodes[node_id] = node

    # -- life cycle --------------------------------------------------------------------------

    def connect(self) -> None:
        bus = self.bus
        try:
            self._network.connect(
                interface=bus.interface, channel=bus.channel, bitrate=bus.bitrate, **bus.options
            )
        except (can.CanError, OSError, ValueError, TypeError) as exc:
            raise BootError(
                None, f"cannot open {bus.interface} channel {bus.channel}: {exc}"
            ) from exc
        self.connected = True
        assert self._network.notifier is not None  # connect() made it
        self._network.notifier.add_listener(_LinkWatch(self._on_frame))

    def close(self) -> None:
        """Disconnect and stop every bus thread. The drives keep the state they are in."""
        if not self.connected:
            return
        self.connected = False
        # The threads are stopped and the bus shut down before canopen re-raises what ended its
        # notifier (a link that died): that was reported when it happened.
        with suppress(can.CanError, OSError):
            self._network.disconnect()

    def boot(self, soft_limits: IntArray) -> None:
        """NMT reset-communication, wait for every boot-up, check identities, configure
        heartbeats, PDOs and the drives (software limits in counts, following-error window,
        profile position mode), go OPERATIONAL. No controlword is sent: no drive is enabled."""
        self._network.nmt.send_command(NMT_COMMANDS["RESET COMMUNICATION"])
        deadline = time.monotonic() + self.settings.boot_timeout_s
        with self._lock:
            while not self._booted.issuperset(ALL_NODES):
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(set(ALL_NODES) - self._booted)
                    raise BootError(
                        missing[0], f"no boot-up within {self.settings.boot_timeout_s} s"
                    )
                self._lock.wait(left)
        for node_id, node in self.nodes.items():
            with self.sdo_fault(node_id, "identity"):
                vendor, product, revision, serial = (
                    int(node.sdo[od.IDENTITY][sub].raw) for sub in (1, 2, 3, 4)
                )
            if product != PRODUCT_CODE:
                raise BootError(node_id, f"product code {product}, expected {PRODUCT_CODE}")
            eds_revision = int(node.object_dictionary.device_information.revision_number or 0)
            self.identity[node_id] = NodeIdentity(vendor, product, revision, serial, eds_revision)
            with self.sdo_fault(node_id, "heartbeat configuration"):
                node.sdo[od.HEARTBEAT_TIME].raw = self.settings.heartbeat_ms
        for joint in JOINT_NODES:
            node = self.nodes[joint]
            # The EDS defaults are the nodes' PDO mapping: no SDO round trips needed.
            node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            node.tpdo[1].add_callback(partial(self._on_tpdo, joint))
            lower, upper = soft_limits[joint - 1]
            window = abs(self.settings.following_error_deg * COUNTS_PER_DEG[joint - 1])
            with self.sdo_fault(joint, "drive configuration"):
                node.sdo[od.SOFTWARE_LIMITS][1].raw = int(lower)
                node.sdo[od.SOFTWARE_LIMITS][2].raw = int(upper)
                node.sdo[od.FOLLOWING_ERROR_WINDOW].raw = round(window)
                node.sdo[od.MODE].raw = od.MODE_PROFILE_POSITION
        self._network.nmt.state = "OPERATIONAL"
        now = time.monotonic()
        with self._lock:
            self._heartbeat_at = dict.fromkeys(ALL_NODES, now)
            self._nmt_state = dict.fromkeys(ALL_NODES, _OPERATIONAL)

    # -- callbacks (notifier thread) ---------------------------------------------------------

    def _on_heartbeat(self, node_id: int, state: int) -> None:
        with self._lock:
            self._heartbeat_at[node_id] = time.monotonic()
            self._nmt_state[node_id] = state
            if state == _BOOT_UP:
                self._booted.add(node_id)
                self._referenced.discard(node_id)  # a node that rebooted may have lost it
            self._lock.notify_all()

    def _on_emcy(self, node_id: int, entry: EmcyError) -> None:
        if entry.code & 0xFF00 == 0:  # error reset: nothing to report
            return
        with self._lock:
            self._emcy.append((node_id, entry))
            self._lock.notify_all()

    def _on_tpdo(self, joint: int, pdo: PdoMap) -> None:
        sample = _Sample(int(pdo["Position actual value"].raw), int(pdo["Statusword"].raw))
        with self._lock:
            if self._round is not None:  # else it answers no SYNC of ours: late, or another's
                self._round[joint] = sample
                self._lock.notify_all()

    # -- faults ------------------------------------------------------------------------------

    def check(self) -> None:
        """Raise the first pending fault: an EMCY, or a node silent for 3 heartbeat periods.

        A silence can be this process's own. A process the machine did not run for a while (a
        loaded computer, a long computation holding the interpreter) finds the nodes'
        heartbeats queued for the notifier thread, not lost, and would name a live node lost
        before the notifier had delivered them. So while the newest frame delivered was sent
        more than 1.5 periods ago (the notifier is behind, or the whole bus is quiet), a silent
        node is named only once that has lasted a period, counted from the first check that saw
        it: long enough for a notifier that is only behind to catch up, whatever held the
        process up. Never blocking: a halt is acted on as soon as ever. While frames are
        current (other nodes beat), a silent node is named at once; when checks come often, a
        whole bus gone quiet is still named at 3 periods."""
        period = self.settings.heartbeat_ms / 1000.0
        with self._lock:
            if self._emcy:
                node_id, entry = self._emcy.pop(0)
                if entry.code == od.EMCY_FOLLOWING_ERROR:
                    raise FollowingError(node_id, f"following error (EMCY 0x{entry.code:04X})")
                raise EmergencyError(node_id, entry.code, entry.get_desc())
            if time.time() - self._newest_frame_sent <= 1.5 * period:
                self._behind_since = None
            elif self._behind_since is None:
                self._behind_since = time.monotonic()
            since = self._behind_since
            if since is None or time.monotonic() - since > period:
                now = time.monotonic()
                for node_id in ALL_NODES:
                    silent = now - self._heartbeat_at[node_id]
                    if silent > 3 * period:
                        raise NodeLostError(node_id, f"no heartbeat for {silent * 1000:.0f} ms")
            for node_id in ALL_NODES:
                if self._nmt_state[node_id] != _OPERATIONAL:
                    raise NodeLostError(
                        node_id, f"left OPERATIONAL (NMT state {self._nmt_state[node_id]})"
                    )

    def _on_frame(self, msg: can.Message) -> None:
        """Every frame the notifier delivers, after canopen's callbacks: when it was sent."""
        self._newest_frame_sent = msg.timestamp

    def clear_emergencies(self) -> None:
        """Forget the EMCYs not yet reported (their cause has been reset)."""
        with self._lock:
            self._emcy.clear()

    @contextmanager
    def sdo_fault(self, node_id: int, what: str) -> Iterator[None]:
        """Turn SDO and bus errors into a BusError naming the node."""
        try:
            yield
        except SDO_ERRORS as exc:
            raise BusError(node_id, f"{what}: {exc}") from exc

    @contextmanager
    def transmit(self, what: str) -> Iterator[None]:
        """An adapter that refuses a frame (ENOBUFS, bus-off) is a bus fault, not a crash."""
        try:
            yield
        except (can.CanError, OSError) as exc:
            raise BusError(None, f"cannot send {what}: {exc}") from exc

    def heartbeats(self) -> dict[int, tuple[float | None, int | None]]:
        """Per node: seconds since its last heartbeat and its NMT state (None if never heard)."""
        now = time.monotonic()
        with self._lock:
            return {
                node: (
                    now - self._heartbeat_at[node] if node in self._heartbeat_at else None,
                    self._nmt_state.get(node),
                )
                for node in ALL_NODES
            }

    def unreferenced(self) -> list[int]:
        """Joints whose encoder is not referenced. A referenced encoder stays so until its node
        reboots (seen as a boot-up), so it is asked only once: five SDO round trips saved on
        every move."""
        out = []
        for joint in JOINT_NODES:
            with self._lock:
                if joint in self._referenced:
                    continue
            with self.sdo_fault(joint, "reference state"):
                referenced = bool(self.nodes[joint].sdo[od.ENCODER_REFERENCED].raw)
            with self._lock:
                if referenced:
                    self._referenced.add(joint)
                else:
                    out.append(joint)
        return out

    # -- SYNC rounds -------------------------------------------------------------------------

    def sync_round(self) -> Mapping[int, _Sample]:
        """One SYNC, and the TPDOs (position + statusword) that answer it within the timeout."""
        with self.round_lock:
            samples: dict[int, _Sample] = {}
            with self._lock:
                self._round = samples
            try:
                with self.transmit("SYNC"):
                    self._network.sync.transmit()
                deadline = time.monotonic() + self.settings.sync_timeout_s
                with self._lock:
                    while len(samples) < len(JOINT_NODES) and time.monotonic() < deadline:
                        self._lock.wait(deadline - time.monotonic())
                    return dict(samples)
            finally:
                with self._lock:
                    self._round = None

    def sample(self) -> JointSample:
        """All five joints on one SYNC (three tries: a lost frame is not yet a fault)."""
        for _ in range(3):
            samples = self.sync_round()
            if len(samples) == len(JOINT_NODES):
                counts = np.array([samples[j].position for j in JOINT_NODES], dtype=np.int64)
                status = np.array([samples[j].status for j in JOINT_NODES], dtype=np.uint16)
                return JointSample(counts, status)
            missing = next(j for j in JOINT_NODES if j not in samples)
            self.check()  # a lost node explains the missing PDO better than a timeout
        raise BusError(missing, "no TPDO after 3 SYNCs")

    def send_control(self, controlword: int, targets: IntArray | None = None) -> None:
        """RPDO to every joint, then SYNC: the joints apply it together, and their TPDOs
        answering that SYNC confirm it was applied."""
        with self.round_lock:
            for joint in JOINT_NODES:
                rpdo = self.nodes[joint].rpdo[1]
                if targets is not None:
                    rpdo["Target position"].raw = int(targets[joint - 1])
                rpdo["Controlword"].raw = controlword
                with self.transmit(f"RPDO to joint {joint}"):
                    rpdo.transmit()
            self.sync_round()


class _LinkWatch(can.Listener):
    """Tells the link each frame the notifier delivered (canopen's listener, added first, has
    handled it by then), and takes python-can's notifier errors (a socketcand link that died),
    so the notifier thread does not end with a traceback on the terminal. The error stays
    recorded in the notifier: canopen raises it from the next send, which the driver turns
    into a BusError."""

    def __init__(self, on_frame: Callable[[can.Message], None]) -> None:
        self.on_frame = on_frame

    def on_message_received(self, msg: can.Message) -> None:
        self.on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        pass
