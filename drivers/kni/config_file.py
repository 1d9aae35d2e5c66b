"""The KNI configuration file (e.g. ``katana6M90A_G.cfg``): read as KNI reads it, rewritten in place.

A stock Katana 450 is driven by Neuronics' KNI library, which loads the arm's encoder mapping and
segment lengths from this file. katanad reads the same values and, after a calibration, writes
the joints' ``angleOffset`` and the segment lengths back, changing nothing but those values.

How KNI 4.3 reads the file (``kni/KNI_4.3.0/src/Base/kmlFactories.cpp``, ``_readEntry``; the keys
are those of its ``get*`` functions, all called by ``CKatana::create`` in ``src/Base/kmlExt.cpp``):

1. Lines. ``getline`` into a 256-byte buffer: a line ends at LF. A line longer than 255 bytes
   (a CR counts) fails the stream, and every later read is empty. ``strtok(line, "\\r")`` then
   cuts the line at its first CR (a CR that starts the line stays: such a line matches nothing),
   and the C string compares stop at a NUL. Nothing else is stripped: no blanks, no comments.
2. Every key is a fresh search from the top of the file (``seekg(0)``), in three steps, first
   match wins each time: the first line that *equals* the section header (``[MOT[1]]``; case and
   blanks count, so ``[INIT] `` is not ``[INIT]``); after it, the first line that equals the
   sub-section header (``[INIT]``), found however far on, in whatever section; after that, the
   first line that *starts with* the key (``strncmp``: no leading blank; ``angleOffsetX`` starts
   with ``angleOffset`` too), again however far on.
3. The value. From the start of that line: the first ``=``, then the first ``"`` after it opens
   the value, the next ``"`` closes it, and a ``;`` must follow somewhere after it; what follows
   the ``;`` (a ``#`` comment, more ``;``) is ignored. The format has no comment syntax: a
   comment is a line that equals no header and starts with no key.
4. Not found. The search loops test the line, never the end of the file: KNI reads empty lines
   forever when a section, sub-section or key is missing. Its end-of-file test after each loop
   fires only when the matching line is the file's last and no LF ends it; then KNI reports the
   header or key missing although it is there.
5. Conversion. ``atoi``/``atof`` (leading blanks skipped, trailing text ignored, no number read
   as 0); ``rotationDirection`` and ``dir`` are +1 when exactly ``DIR_POSITIVE`` and -1 when
   anything else; ``enable`` is true when exactly ``TRUE``.

What this module implements: steps 1-3 exactly, so it finds the very line KNI reads (first match
wins: a duplicate key later in a sub-section, or a second section of the same name, is never
read). It refuses (``KniConfigError``, naming file, line, section, sub-section and key) every
file on which KNI would hang, misread, or read another block's value, which KNI does silently:

- a missing section, sub-section or key (KNI: hangs), and a matching line that is the last one
  with no LF after it (KNI: "not found");
- a sub-section KNI finds only after the next section header (``[KATANA]``, ``[ENDEFFECTOR]``,
  ``[MOT[n]]``, ``[SCT[n]]``), and a key KNI finds only after the next line starting with ``[``:
  a key missing from motor 2 would be read from motor 3. (KNI 4.3's own ``katana6M90A_G.cfg``
  has one: ``[MOT[3]]`` spells ``crash_limit_lin	_nmp`` with a tab, so KNI takes ``[MOT[4]]``'s.)
  A key present only in an *earlier* motor's section is simply missing: the search never goes
  back;
- a line longer than 255 bytes at or before a line KNI reads;
- a value whose ``=``, quotes or ``;`` are not all before the line's first CR. (Stricter than
  KNI, whose buffer keeps the bytes after a CR in mid-line; no real file has one.)
- a value ``atoi``/``atof`` would read leniently: an integer must be ``[+-]digits``, a decimal
  ``[+-]digits[.digits][(e|E)[+-]digits]``, blanks or tabs around it allowed (which ``atoi``
  and ``atof`` read the same way). ``""``, ``"12abc"``, ``"inf"``, ``"0x10"`` are refused rather
  than read as 0, 12, infinity or 0. Decimals use ``.``, as ``atof`` in the C locale;
- a ``rotationDirection`` other than ``DIR_POSITIVE``/``DIR_NEGATIVE`` (KNI takes a typo as -1);
- values that do not fit: ``encoderOffset``, ``encoderPositionAfter`` and the far end of the
  joint's range outside KNI's signed 16-bit positions (the far end as KNI computes it:
  ``encoderOffset - rotationDirection * trunc(encodersPerCycle * angleRange / 360)``); an
  ``encodersPerCycle`` that is not positive (KNI divides by it; the sign is
  ``rotationDirection``'s); a decimal beyond a double; a segment length that is not positive;
- values no Katana 450 can have (``config_band``), in every file read and every file written.

KNI's motors are 0-based: ``[MOT[0]]`` .. ``[MOT[4]]`` are joints 1-5 and ``[MOT[5]]`` is the
gripper, which katanad neither reads nor writes. Everything here is pure, on bytes.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from .config_band import joint_problem, segment_problem
from .errors import KniConfigError

#: katanad's joints, each KNI motor ``[MOT[joint - 1]]``.
JOINTS = range(1, 6)
#: The end effector's segment lengths KNI reads: ``segment1`` .. ``segment4``.
SEGMENTS = range(1, 5)
INIT = "[INIT]"
CALIBRATION = "[CALIBRATION]"
ENDEFFECTOR = "[ENDEFFECTOR]"
GENERAL = "[GENERAL]"
#: The longest line KNI's 256-byte getline buffer takes whole.
KNI_LINE_LIMIT = 255
#: KNI positions (encoder counts) travel as signed 16-bit values.
POSITION_LIMITS = (-32768, 32767)
#: ``encodersPerCycle`` is a C ``int`` in KNI.
_C_INT_LIMITS = (-(2**31), 2**31 - 1)
#: Decimals written with this many places at most: 1e-9 deg or mm is far below anything a
#: calibration resolves, and the text stays readable.
WRITTEN_DECIMALS = 9

_SECTION_HEADER = re.compile(rb"\[(?:KATANA|ENDEFFECTOR|(?:MOT|SCT)\[[0-9]+\])\]")
_INTEGER = re.compile(rb"[ \t]*([+-]?[0-9]+)[ \t]*")
_DECIMAL = re.compile(rb"[ \t]*([+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)[ \t]*")
_DIRECTIONS = {b"DIR_POSITIVE": 1, b"DIR_NEGATIVE": -1}


def motor_section(joint: int) -> str:
    """The section header of a joint's motor: joint 1 is KNI's ``[MOT[0]]``."""
    return f"[MOT[{joint - 1}]]"


def segment_key(segment: int) -> str:
    return f"segment{segment}"


@dataclass(frozen=True)
class MotorInit:
    """One motor's ``[INIT]`` sub-section: the encoder mapping
    ``kni angle = angle_offset_deg - (enc - encoder_offset) * 360 / (encoders_per_cycle *
    rotation_direction)``, with the mechanical stop at ``enc = encoder_offset``."""

    encoder_offset: int
    encoders_per_cycle: int
    angle_offset_deg: float
    angle_range_deg: float
    rotation_direction: int  # +1 DIR_POSITIVE, -1 DIR_NEGATIVE

    @property
    def far_end(self) -> int:
        """The count at the other end of the joint's range from ``encoder_offset``, as KNI
        computes it (``CMotBase::setInitialParameters``: truncated toward zero)."""
        span = int(self.encoders_per_cycle * self.angle_range_deg / 360.0)
        return self.encoder_offset - self.rotation_direction * span

    @property
    def encoder_range(self) -> tuple[int, int]:
        """The joint's encoder range (min, max) in counts."""
        low, high = sorted((self.encoder_offset, self.far_end))
        return low, high


@dataclass(frozen=True)
class KniConfig:
    """What katanad reads of a KNI configuration file: ``motors`` and ``encoder_position_after``
    by joint (1-5), ``segments_mm`` = ``segment1`` .. ``segment4`` in order."""

    motors: Mapping[int, MotorInit]
    #: ``[CALIBRATION] encoderPositionAfter`` per joint: where KNI moves a motor after finding
    #: its stop. KNI reads it for every motor, so it is required as the ``[INIT]`` keys are.
    encoder_position_after: Mapping[int, int]
    segments_mm: tuple[float, float, float, float]

    @property
    def angle_offsets_deg(self) -> tuple[float, ...]:
        """Each joint's ``angleOffset``, joints 1-5 in order."""
        return tuple(self.motors[j].angle_offset_deg for j in JOINTS)


@dataclass(frozen=True)
class _Line:
    number: int  # 1-based, as an editor counts
    start: int  # offset of the line's first byte in the file
    raw: bytes  # without its LF
    terminated: bool  # an LF follows (only the last line may lack one)

    @property
    def text(self) -> bytes:
        """The line as KNI compares it: cut at a NUL (C strings), then at the first CR that
        does not start the line (strtok skips leading delimiters). Always a prefix of ``raw``,
        so offsets into it are offsets into the line."""
        text = self.raw.split(b"\0", 1)[0]
        body = text.lstrip(b"\r")
        cut = body.find(b"\r")
        return text if cut < 0 else text[: len(text) - len(body) + cut]


@dataclass(frozen=True)
class _Entry:
    """The line KNI reads for one key, and where its value lies in the file."""

    line: _Line
    value_start: int
    value_end: int
    section: str
    subsection: str
    key: str

    @property
    def value(self) -> bytes:
        return self.line.raw[self.value_start - self.line.start : self.value_end - self.line.start]

    def shown(self) -> str:
        return self.value.decode("ascii", "backslashreplace")


def _split_lines(data: bytes) -> list[_Line]:
    lines: list[_Line] = []
    start = 0
    for number, raw in enumerate(data.split(b"\n"), start=1):
        end = start + len(raw)
        terminated = end < len(data)
        if raw or terminated:  # the empty piece after a final LF is no line: getline reads none
            lines.append(_Line(number, start, raw, terminated))
        start = end + 1
    return lines


class _Reader:
    """KNI's search, over one file's lines, with katanad's refusals (module docstring)."""

    def __init__(self, data: bytes, where: str) -> None:
        self._where = where
        self._lines = _split_lines(data)
        self._first_overlong = next(
            (i for i, line in enumerate(self._lines) if len(line.raw) > KNI_LINE_LIMIT),
            len(self._lines),
        )

    def error(self, entry: _Entry, problem: str) -> KniConfigError:
        return KniConfigError(
            self._where,
            problem,
            line=entry.line.number,
            section=entry.section,
            subsection=entry.subsection,
            key=entry.key,
        )

    def entry(self, section: str, subsection: str, key: str) -> _Entry:
        """The line KNI reads for ``key`` and its value's place; raises where KNI would hang,
        misread, or read another block's line."""

        def fail(problem: str, line: int | None = None) -> KniConfigError:
            return KniConfigError(
                self._where, problem, line=line, section=section, subsection=subsection, key=key
            )

        section_bytes, subsection_bytes, key_bytes = (
            name.encode("ascii") for name in (section, subsection, key)
        )
        section_at = self._search(0, lambda text: text == section_bytes, fail)
        if section_at is None:
            raise fail(f"no line {section} (KNI would search past the end of the file for ever)")
        next_section = self._next(section_at + 1, _is_section_header)
        subsection_at = self._search(section_at + 1, lambda text: text == subsection_bytes, fail)
        if subsection_at is None or subsection_at >= next_section:
            problem = f"the section has no line {subsection}"
            if subsection_at is not None:
                problem += f" (KNI would take line {self._describe(subsection_at)})"
            raise fail(problem, self._number(section_at))
        next_header = self._next(subsection_at + 1, lambda text: text.startswith(b"["))
        key_at = self._search(subsection_at + 1, lambda text: text.startswith(key_bytes), fail)
        if key_at is None or key_at >= next_header:
            problem = f"no line of the sub-section starts with {key!r}"
            if key_at is not None:
                problem += f" (KNI would read line {self._describe(key_at)})"
            raise fail(problem, self._number(subsection_at))
        return self._value(self._lines[key_at], section, subsection, key, fail)

    def _search(
        self,
        start: int,
        matches: Callable[[bytes], bool],
        fail: Callable[[str, int | None], KniConfigError],
    ) -> int | None:
        """KNI's search loop: the first line from ``start`` on that matches."""
        for index in range(start, len(self._lines)):
            line = self._lines[index]
            if index >= self._first_overlong:
                raise fail(
                    f"the line is {len(line.raw)} bytes long: KNI reads at most "
                    f"{KNI_LINE_LIMIT} bytes of a line and then nothing more of the file",
                    line.number,
                )
            if matches(line.text):
                if not line.terminated:
                    raise fail(
                        "no newline ends the file's last line: KNI reports it missing",
                        line.number,
                    )
                return index
        return None

    def _next(self, start: int, matches: Callable[[bytes], bool]) -> int:
        """Index of the next line from ``start`` on that matches, or past the end."""
        return next(
            (i for i in range(start, len(self._lines)) if matches(self._lines[i].text)),
            len(self._lines),
        )

    def _number(self, index: int) -> int:
        return self._lines[index].number

    def _describe(self, index: int) -> str:
        """``"170, in [MOT[2]] [INIT]"``: a line and the block it belongs to."""
        headers = [line.text for line in self._lines[: index + 1] if line.text.startswith(b"[")]
        sections = [text for text in headers if _is_section_header(text)]
        block = [sections[-1]] if sections else []
        if headers and headers[-1] not in block:
            block.append(headers[-1])
        names = " ".join(name.decode("ascii", "backslashreplace") for name in block)
        return f"{self._number(index)}, in {names}" if names else str(self._number(index))

    @staticmethod
    def _value(
        line: _Line,
        section: str,
        subsection: str,
        key: str,
        fail: Callable[[str, int | None], KniConfigError],
    ) -> _Entry:
        text = line.text
        shown = text.decode("ascii", "backslashreplace")
        equals = text.find(b"=")
        if equals < 0:
            raise fail(f"no '=' in {shown!r}", line.number)
        opening = text.find(b'"', equals + 1)
        if opening < 0:
            raise fail(f"no value in double quotes after the '=' in {shown!r}", line.number)
        closing = text.find(b'"', opening + 1)
        if closing < 0:
            raise fail(f"no closing double quote in {shown!r}", line.number)
        if text.find(b";", closing + 1) < 0:
            raise fail(f"no ';' after the value in {shown!r}", line.number)
        return _Entry(
            line, line.start + opening + 1, line.start + closing, section, subsection, key
        )

    # -- values ------------------------------------------------------------------------------

    def integer(self, entry: _Entry, limits: tuple[int, int], what: str) -> int:
        match = _INTEGER.fullmatch(entry.value)
        if match is None:
            raise self.error(entry, f'"{entry.shown()}" is not an integer')
        value = int(match[1])
        if not limits[0] <= value <= limits[1]:
            raise self.error(entry, f"{value} does not fit {what} ({limits[0]} .. {limits[1]})")
        return value

    def decimal(self, entry: _Entry) -> float:
        match = _DECIMAL.fullmatch(entry.value)
        if match is None:
            raise self.error(entry, f'"{entry.shown()}" is not a decimal number')
        value = float(match[1])
        if not math.isfinite(value):
            raise self.error(entry, f'"{entry.shown()}" does not fit a double')
        return value

    def direction(self, entry: _Entry) -> int:
        if entry.value not in _DIRECTIONS:
            raise self.error(
                entry,
                f'"{entry.shown()}" is neither "DIR_POSITIVE" nor "DIR_NEGATIVE" '
                "(KNI would take it as DIR_NEGATIVE)",
            )
        return _DIRECTIONS[entry.value]


def _is_section_header(text: bytes) -> bool:
    return _SECTION_HEADER.fullmatch(text) is not None


def _motor_init(reader: _Reader, joint: int) -> MotorInit:
    section = motor_section(joint)
    offset_entry = reader.entry(section, INIT, "encoderOffset")
    offset = reader.integer(offset_entry, POSITION_LIMITS, "KNI's signed 16-bit positions")
    per_cycle_entry = reader.entry(section, INIT, "encodersPerCycle")
    per_cycle = reader.integer(per_cycle_entry, _C_INT_LIMITS, "a C int")
    if per_cycle <= 0:
        raise reader.error(
            per_cycle_entry,
            f"{per_cycle} encoders per cycle: they must be positive "
            "(KNI divides by them; the direction is rotationDirection's)",
        )
    _plausible(reader, joint, per_cycle_entry, per_cycle)
    entry = reader.entry(section, INIT, "rotationDirection")
    direction = int(_plausible(reader, joint, entry, reader.direction(entry)))
    entry = reader.entry(section, INIT, "angleOffset")
    angle_offset = _plausible(reader, joint, entry, reader.decimal(entry))
    range_entry = reader.entry(section, INIT, "angleRange")
    angle_range = reader.decimal(range_entry)
    motor = MotorInit(offset, per_cycle, angle_offset, angle_range, direction)
    if not POSITION_LIMITS[0] <= motor.far_end <= POSITION_LIMITS[1]:
        raise reader.error(
            range_entry,
            f"the joint's range ends at count {motor.far_end}, outside KNI's signed 16-bit "
            "positions",
        )
    _plausible(reader, joint, range_entry, angle_range)
    return motor


def _plausible(reader: _Reader, joint: int, entry: _Entry, value: float) -> float:
    if problem := joint_problem(joint, entry.key, value, entry.shown()):
        raise reader.error(entry, problem)
    return value


def _segment(reader: _Reader, segment: int) -> float:
    entry = reader.entry(ENDEFFECTOR, GENERAL, segment_key(segment))
    value = reader.decimal(entry)
    if problem := segment_problem(segment, value, entry.shown()):
        raise reader.error(entry, problem)
    return value


def _position_after(reader: _Reader, joint: int, motor: MotorInit) -> int:
    """``encoderPositionAfter``, where calibration leaves the motor: inside the joint's range."""
    entry = reader.entry(motor_section(joint), CALIBRATION, "encoderPositionAfter")
    value = reader.integer(entry, POSITION_LIMITS, "KNI's signed 16-bit positions")
    low, high = motor.encoder_range
    if not low <= value <= high:
        raise reader.error(entry, f"{value} is outside the joint's encoder range {low} .. {high}")
    return value


def _parse(reader: _Reader) -> KniConfig:
    motors = {joint: _motor_init(reader, joint) for joint in JOINTS}
    after = {joint: _position_after(reader, joint, motors[joint]) for joint in JOINTS}
    s1, s2, s3, s4 = (_segment(reader, segment) for segment in SEGMENTS)
    return KniConfig(MappingProxyType(motors), MappingProxyType(after), (s1, s2, s3, s4))


def parse_config(data: bytes, where: str) -> KniConfig:
    """What KNI reads from the configuration file ``data`` (``where`` names it in errors)."""
    return _parse(_Reader(data, where))


def read_entry(data: bytes, section: str, subsection: str, key: str, where: str) -> str:
    """The value text KNI reads for one key (e.g. ``"[KATANA]", "[GENERAL]", "type"``), found
    and checked as ``parse_config`` finds its keys; ASCII, or ``KniConfigError``."""
    reader = _Reader(data, where)
    entry = reader.entry(section, subsection, key)
    try:
        return entry.value.decode("ascii")
    except UnicodeDecodeError:
        raise reader.error(entry, f'"{entry.shown()}" is not ASCII') from None


def format_value(value: float) -> str:
    """``value`` as written into the file: fixed point, at most ``WRITTEN_DECIMALS`` places,
    trailing zeros dropped (124.25, 190, -0.000000001); never ``-0``, which reads back as 0
    but looks like a sign error."""
    text = f"{value:.{WRITTEN_DECIMALS}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def rewrite_config(
    data: bytes,
    angle_offsets_deg: Mapping[int, float],
    segments_mm: Mapping[int, float],
    where: str,
) -> bytes:
    """``data`` with new ``angleOffset`` values (by joint 1-5) and segment lengths (by segment
    1-4): only the text between the quotes of the lines KNI reads for them changes; every
    other byte (comments, blanks, CRLF line ends, duplicates KNI never reads, trailing bytes)
    stays. A value whose text already reads as the new number keeps its text, so writing the
    values a file holds gives the file back byte for byte. The file must parse before, and
    parses after, with the new values read back to within 1e-9."""
    reader = _Reader(data, where)
    _parse(reader)  # never write into a file KNI (or katanad) would not read
    edits: list[tuple[_Entry, float]] = []
    for joint, value in angle_offsets_deg.items():
        if joint not in JOINTS:
            raise KniConfigError(where, f"no joint {joint} to write an angleOffset for (1-5)")
        edits.append((reader.entry(motor_section(joint), INIT, "angleOffset"), value))
    for segment, value in segments_mm.items():
        if segment not in SEGMENTS:
            raise KniConfigError(where, f"no segment{segment} to write (segment1-segment4)")
        entry = reader.entry(ENDEFFECTOR, GENERAL, segment_key(segment))
        if not value > 0:
            raise reader.error(entry, f"refusing to write {value!r}: a length must be positive")
        edits.append((entry, value))
    result = bytearray(data)
    # From the end backwards, so a value of another length moves nothing not yet replaced.
    for entry, value in sorted(edits, key=lambda edit: edit[0].value_start, reverse=True):
        if not math.isfinite(value):
            raise reader.error(entry, f"refusing to write {value!r}: not a finite number")
        if reader.decimal(entry) == value:
            continue
        text = format_value(value).encode("ascii")
        length = len(entry.line.raw) - len(entry.value) + len(text)
        if length > KNI_LINE_LIMIT:
            raise reader.error(
                entry, f"writing {text.decode()} makes the line {length} bytes, over KNI's 255"
            )
        result[entry.value_start : entry.value_end] = text
    written = bytes(result)
    _check_written(parse_config(written, where), angle_offsets_deg, segments_mm, where)
    return written


def _check_written(
    config: KniConfig,
    angle_offsets_deg: Mapping[int, float],
    segments_mm: Mapping[int, float],
    where: str,
) -> None:
    """The rewritten file reads back the values written: a last guard before it is saved."""
    read = [
        (f"joint {j} angleOffset", config.motors[j].angle_offset_deg, v)
        for j, v in angle_offsets_deg.items()
    ]
    read += [(f"segment{s}", config.segments_mm[s - 1], v) for s, v in segments_mm.items()]
    for name, got, wanted in read:
        if abs(got - wanted) > 1e-9:
            raise KniConfigError(where, f"{name} reads back as {got!r}, not {wanted!r}")
