"""Tracker emulator: a loopback TCP server speaking NDI BX and the raw-marker JSONL stream.

Frames come from a frame clock at ``rate_hz``. For frame k the emulator reads the truth tool pose
(nominal base frame) from its :class:`PoseSource`, moves it into the tracker frame with the
configured base transform, places the markers, adds Gaussian noise per axis, occludes and drops as
configured; the random draws of frame k come from a generator seeded with (seed, k), so every
client sees the same frame k. JSONL clients get every delivered frame as it happens; NDI clients
poll with BX and get the latest delivered frame fitted as a rigid body (translation = tool point,
quaternion of the tool rotation, RMS of the fit). Both protocols share one port: a connection
whose first line is a JSON object is a marker stream, anything else is NDI.
"""

from __future__ import annotations

import contextlib
import dataclasses
import socket
import threading
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol, Self

import numpy as np
from scipy.spatial.transform import Rotation

from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import N_JOINTS, NOMINAL, FloatArray

from ..tracker.errors import CrcError, RigidFitError, TrackerProtocolError
from ..tracker.markers import MarkerFrame, encode_marker_line
from ..tracker.ndi import (
    HANDLE_DISABLED,
    HANDLE_MISSING,
    HANDLE_VALID,
    PHSR_ALL,
    PHSR_ENABLED,
    PHSR_NOT_ENABLED,
    PHSR_NOT_INITIALISED,
    PHSR_TO_FREE,
    PORT_ENABLED,
    PORT_INITIALISED,
    PORT_OCCUPIED,
    BxHandle,
    BxReply,
    PortHandle,
    decode_command,
    encode_bx,
    encode_error,
    encode_phsr,
    encode_reply,
    parse_bx_options,
)
from ..tracker.rigid import (
    DEFAULT_GEOMETRY,
    DEFAULT_MAX_RMS_MM,
    MarkerGeometry,
    fit_tool_pose,
)
from ..tracker.transform import (
    PAPER_BASE,
    BaseTransform,
    base_to_tracker,
    rotation_to_tracker,
)

LOOPBACK = "127.0.0.1"
#: A real optical tracker's frame rate, and the one an instant (speed 0) emulator serves: as
#: fast as a client polls, so emulated campaigns are not paced by a clock that isn't there.
REAL_RATE_HZ = 100.0
INSTANT_RATE_HZ = 5000.0


def frame_rate_for(speed: float) -> float:
    """The emulated tracker's frame rate when the arm emulator runs at ``speed``."""
    return INSTANT_RATE_HZ if speed == 0 else REAL_RATE_HZ * max(1.0, speed)


_POLL_S = 0.05  # how often blocked threads look at the stop flag
_SEND_TIMEOUT_S = 2.0
_MAX_COMMAND_BYTES = 1024


class PoseSource(Protocol):
    """Where the emulated tool really is: the arm emulator, or :class:`KinematicPoseSource`."""

    def true_tool_pose(self) -> tuple[FloatArray, FloatArray]:
        """Tool point (3,) in mm and rotation (3, 3), in the robot's nominal base frame."""
        ...


class KinematicPoseSource:
    """The truth model at a settable joint configuration, for running without the arm emulator."""

    def __init__(self, params: FloatArray = NOMINAL, q_deg: FloatArray | None = None) -> None:
        self._params = np.array(params, dtype=float)
        self._lock = threading.Lock()
        self._q = np.zeros(N_JOINTS)
        self.set_joints(np.zeros(N_JOINTS) if q_deg is None else q_deg)

    def set_joints(self, q_deg: FloatArray) -> None:
        """Move the (instantly moving) arm to joint angles ``q_deg`` (5,) in degrees."""
        q = np.array(q_deg, dtype=float)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"joint angles must be ({N_JOINTS},), got {q.shape}")
        with self._lock:
            self._q = q

    def true_tool_pose(self) -> tuple[FloatArray, FloatArray]:
        """Tool pose of the truth model at the current joints."""
        with self._lock:
            pose = forward_kinematics(self._q[None], self._params)
        return pose.position[0], pose.rotation[0]


@dataclass(frozen=True)
class TrackerEmulatorConfig:
    """Behaviour of the emulated tracker; may be replaced while it runs (``emulator.config = ...``).

    ``occluded_markers`` are hidden in every frame, others each with ``occlusion_probability``;
    a frame is lost with ``drop_probability`` (its number is skipped). ``disconnect_after_frames``
    makes the server cut each connection, halfway through a message, after that many frames.
    """

    noise_sigma_mm: float = 0.01
    rate_hz: float = 100.0
    occluded_markers: frozenset[int] = frozenset()
    occlusion_probability: float = 0.0
    drop_probability: float = 0.0
    disconnect_after_frames: int | None = None
    geometry: MarkerGeometry = DEFAULT_GEOMETRY
    base: BaseTransform = PAPER_BASE
    max_fit_rms_mm: float = DEFAULT_MAX_RMS_MM
    handle: int = 0x01
    seed: int = 0

    def __post_init__(self) -> None:
        if self.noise_sigma_mm < 0 or self.rate_hz <= 0:
            raise ValueError("noise_sigma_mm must be >= 0 and rate_hz > 0")
        for name in ("occlusion_probability", "drop_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be within [0, 1]")
        bad = [m for m in self.occluded_markers if not 0 <= m < self.geometry.count]
        if bad:
            raise ValueError(f"occluded marker index {bad} outside 0..{self.geometry.count - 1}")
        if self.disconnect_after_frames is not None and self.disconnect_after_frames < 1:
            raise ValueError("disconnect_after_frames must be >= 1 or None")
        if not 0 < self.handle < 256:
            raise ValueError("handle must be 1..255")


class _FaultSwitchError(Exception):
    """The session's frame budget is spent: cut the connection (the fault switch)."""


@dataclass(eq=False)  # hashed by identity: one per connection
class _Session:
    sock: socket.socket
    frames_served: int = 0


class TrackerEmulator:
    """The emulated tracker on 127.0.0.1 (``port=0`` picks a free port; see ``.port``)."""

    def __init__(
        self,
        source: PoseSource,
        config: TrackerEmulatorConfig | None = None,
        *,
        port: int = 0,
    ) -> None:
        self._source = source
        self._config = config or TrackerEmulatorConfig()
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._accept_thread: threading.Thread | None = None
        self._threads: list[threading.Thread] = []  # one per connection
        self._sessions: set[_Session] = set()
        self._cache: tuple[int, MarkerFrame | None] | None = None
        self._last_delivered: MarkerFrame | None = None
        self._k0 = 0
        self._t0 = time.monotonic()
        #: Connections accepted since start.
        self.connections_accepted = 0

    # --- lifecycle ---

    @property
    def port(self) -> int:
        """The TCP port being served (valid after ``start``)."""
        if self._listener is None:
            raise RuntimeError("tracker emulator is not started")
        return int(self._listener.getsockname()[1])

    def start(self) -> None:
        """Bind 127.0.0.1 and serve in background threads."""
        if self._listener is not None:
            raise RuntimeError("tracker emulator already started")
        self._stop.clear()
        self._listener = socket.create_server((LOOPBACK, self._requested_port))
        self._listener.settimeout(_POLL_S)
        self._restart_clock(0)
        self._accept_thread = threading.Thread(
            target=self._accept_loop,
            args=(self._listener,),
            name="tracker-emulator-accept",
            daemon=True,
        )
        self._accept_thread.start()

    def stop(self) -> None:
        """Close every connection and the port, and join all threads."""
        self._stop.set()
        if self._accept_thread is not None:  # first, so no connection arrives after the cut
            self._accept_thread.join(timeout=5.0)
        self.disconnect_clients()
        for thread in self._threads:
            thread.join(timeout=5.0)
        left = [t for t in (self._accept_thread, *self._threads) if t is not None and t.is_alive()]
        self._accept_thread, self._threads = None, []
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        if left:
            raise RuntimeError(f"tracker emulator threads did not stop: {left}")

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    @property
    def config(self) -> TrackerEmulatorConfig:
        """The configuration in force."""
        return self._config

    @config.setter
    def config(self, config: TrackerEmulatorConfig) -> None:
        with self._lock:
            current = self._current_frame_number()
            self._config = config
            self._cache = None
            self._restart_clock(current + 1)

    def disconnect_clients(self) -> int:
        """Cut every open connection now (clients see the peer close); returns how many."""
        with self._lock:
            sessions = list(self._sessions)
        for session in sessions:
            _shutdown(session.sock)
        return len(sessions)

    # --- frames ---

    def _restart_clock(self, k0: int) -> None:
        self._k0, self._t0 = k0, time.monotonic()

    def _current_frame_number(self) -> int:
        return self._k0 + int((time.monotonic() - self._t0) * self._config.rate_hz)

    def _frame_time(self, k: int) -> float:
        return self._t0 + (k - self._k0) / self._config.rate_hz

    def frame(self, k: int) -> MarkerFrame | None:
        """Markers of frame ``k`` in the tracker frame (NaN where occluded); None if dropped."""
        with self._lock:
            if self._cache is not None and self._cache[0] == k:
                return self._cache[1]
            cfg = self._config
            rng = np.random.default_rng([cfg.seed, k])
            made: MarkerFrame | None = None
            if rng.random() >= cfg.drop_probability:
                position, rotation = self._source.true_tool_pose()
                tool = base_to_tracker(position, cfg.base)
                axes = rotation_to_tracker(rotation, cfg.base)
                markers = tool + cfg.geometry.points @ axes.T
                markers = markers + rng.normal(0.0, cfg.noise_sigma_mm, markers.shape)
                hidden = rng.random(cfg.geometry.count) < cfg.occlusion_probability
                hidden[list(cfg.occluded_markers)] = True
                markers[hidden] = np.nan
                wall = self._frame_time(k) - time.monotonic() + time.time()
                made = MarkerFrame(k, wall, markers)
                self._last_delivered = made
            self._cache = (k, made)
            return made

    def _latest_frame(self) -> MarkerFrame | None:
        """What BX reports: the current frame, or the last delivered one if it was dropped."""
        made = self.frame(self._current_frame_number())
        return made if made is not None else self._last_delivered

    # --- serving ---

    def _accept_loop(self, listener: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            sock.settimeout(_POLL_S)
            session = _Session(sock)
            with self._lock:
                self._sessions.add(session)
                self.connections_accepted += 1
                self._threads = [t for t in self._threads if t.is_alive()]
            thread = threading.Thread(
                target=self._serve,
                args=(session,),
                name=f"tracker-emulator-session-{self.connections_accepted}",
                daemon=True,
            )
            self._threads.append(thread)
            thread.start()

    def _serve(self, session: _Session) -> None:
        buffer = bytearray()
        try:
            first = self._read_message(session.sock, buffer)
            if first is None:
                return
            if first.lstrip().startswith(b"{"):
                self._stream_markers(session)
            else:
                self._serve_ndi(session, first, buffer)
        except (OSError, _FaultSwitchError):
            pass  # the client went away, or the fault switch cut it
        finally:
            _shutdown(session.sock)
            session.sock.close()
            with self._lock:
                self._sessions.discard(session)

    def _read_message(self, sock: socket.socket, buffer: bytearray) -> bytes | None:
        """The next CR- or LF-terminated message (without terminator); None when closed."""
        while True:
            stripped = buffer.lstrip(b"\r\n")
            buffer[:] = stripped
            ends = [i for i in (buffer.find(b"\r"), buffer.find(b"\n")) if i >= 0]
            if ends:
                end = min(ends)
                message = bytes(buffer[:end])
                del buffer[: end + 1]
                return message
            if len(buffer) > _MAX_COMMAND_BYTES:
                raise OSError("command too long")
            try:
                data = sock.recv(4096)
            except TimeoutError:
                if self._stop.is_set():
                    return None
                continue
            if not data:
                return None
            buffer += data

    def _send(self, session: _Session, data: bytes, is_frame: bool) -> None:
        """Send one message; the fault switch sends half of the frame after the budget is spent."""
        limit = self._config.disconnect_after_frames
        session.sock.settimeout(_SEND_TIMEOUT_S)
        try:
            if is_frame and limit is not None and session.frames_served >= limit:
                session.sock.sendall(data[: len(data) // 2])
                raise _FaultSwitchError
            session.sock.sendall(data)
        finally:
            session.sock.settimeout(_POLL_S)
        if is_frame:
            session.frames_served += 1

    def _stream_markers(self, session: _Session) -> None:
        """Send every frame in order; a thread more than a second behind skips ahead."""
        next_k = self._current_frame_number() + 1
        while not self._stop.is_set():
            wait = self._frame_time(next_k) - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, _POLL_S))
                continue
            next_k = max(next_k, self._current_frame_number() - int(self._config.rate_hz))
            made = self.frame(next_k)
            if made is not None:
                self._send(session, encode_marker_line(made), is_frame=True)
            next_k += 1

    def _serve_ndi(self, session: _Session, first: bytes, buffer: bytearray) -> None:
        state = _NdiState(self._config.handle)
        message: bytes | None = first
        while message is not None and not self._stop.is_set():
            reply, is_frame = self._ndi_reply(state, message)
            self._send(session, reply, is_frame)
            message = self._read_message(session.sock, buffer)

    def _ndi_reply(self, state: _NdiState, line: bytes) -> tuple[bytes, bool]:
        try:
            command = decode_command(line)
        except TrackerProtocolError as exc:
            return encode_error(0x04 if isinstance(exc, CrcError) else 0x01), False
        if command.name == "BX":
            if not state.tracking:
                return encode_error(0x0C), False
            try:
                options = parse_bx_options(command.params)
            except TrackerProtocolError:
                return encode_error(0x23), False
            return encode_bx(self._bx_reply(state), options), True
        return state.handle_setup(command.name, command.params), False

    def _bx_reply(self, state: _NdiState) -> BxReply:
        cfg = self._config
        if state.port_status & PORT_ENABLED == 0:
            return BxReply((BxHandle(state.handle, HANDLE_DISABLED),), 0)
        made = self._latest_frame()
        frame = made.frame if made is not None else 0  # 0: no frame delivered yet
        missing = BxHandle(state.handle, HANDLE_MISSING, port_status=state.port_status, frame=frame)
        if made is None:
            return BxReply((missing,), 0)
        try:
            rotation, position, rms = fit_tool_pose(made.markers, cfg.geometry, cfg.max_fit_rms_mm)
        except RigidFitError:
            return BxReply((missing,), 0)
        q = Rotation.from_matrix(rotation).as_quat(scalar_first=True)
        valid = dataclasses.replace(
            missing,
            status=HANDLE_VALID,
            quaternion=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            translation=(float(position[0]), float(position[1]), float(position[2])),
            rms=rms,
        )
        return BxReply((valid,), 0)


class _NdiState:
    """One NDI session's set-up state: INIT, the tool's port handle, tracking mode."""

    def __init__(self, handle: int) -> None:
        self.handle = handle
        self.initialised = False
        self.tracking = False
        self.port_status = PORT_OCCUPIED

    def handle_setup(self, name: str, params: str) -> bytes:
        """The reply to a non-BX command."""
        if name == "INIT":
            self.initialised, self.tracking, self.port_status = True, False, PORT_OCCUPIED
            return encode_reply("OKAY")
        if name not in ("PHSR", "PINIT", "PENA", "TSTART", "TSTOP"):
            return encode_error(0x01)
        if not self.initialised:
            return encode_error(0x10)
        if name == "PHSR":
            return self._phsr(params)
        if name == "TSTART":
            if self.tracking:
                return encode_error(0x0C)
            self.tracking = True
            return encode_reply("OKAY")
        if name == "TSTOP":
            self.tracking = False
            return encode_reply("OKAY")
        if self.tracking:  # PINIT and PENA are set-up mode commands
            return encode_error(0x0C)
        if len(params) < 2 or params[:2].upper() != f"{self.handle:02X}":
            return encode_error(0x08 if len(params) >= 2 else 0x07)
        if name == "PINIT":
            self.port_status |= PORT_INITIALISED
            return encode_reply("OKAY")
        if len(params) != 3 or params[2].upper() not in "SDB":
            return encode_error(0x07)
        if not self.port_status & PORT_INITIALISED:
            return encode_error(0x0E)
        self.port_status |= PORT_ENABLED
        return encode_reply("OKAY")

    def _phsr(self, params: str) -> bytes:
        option = int(params, 16) if len(params) == 2 and _is_hex(params) else PHSR_ALL
        if (params and (len(params) != 2 or not _is_hex(params))) or option > PHSR_ENABLED:
            return encode_error(0x23)
        initialised = bool(self.port_status & PORT_INITIALISED)
        enabled = bool(self.port_status & PORT_ENABLED)
        listed = {
            PHSR_ALL: True,
            PHSR_TO_FREE: False,
            PHSR_NOT_INITIALISED: not initialised,
            PHSR_NOT_ENABLED: initialised and not enabled,
            PHSR_ENABLED: enabled,
        }[option]
        handles = [PortHandle(self.handle, self.port_status)] if listed else []
        return encode_reply(encode_phsr(handles))


def _is_hex(text: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in text)


def _shutdown(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):  # already closed or never connected
        sock.shutdown(socket.SHUT_RDWR)
