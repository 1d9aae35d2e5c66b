"""The KNI configuration file: read as KNI 4.3 reads it, rewritten changing only value bytes.

The facts of the format are in ``drivers/kni/config_file.py``'s docstring. ``kni_value_span``
below is a second, independent reader written from those facts alone (it does not use the
module), so the module's reading and rewriting are checked against it, not against themselves.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import pytest
from cli import run_katanad
from hypothesis import given, settings
from hypothesis import strategies as st

from katanad.drivers.kni import config_file as kcfg
from katanad.drivers.kni.config_band import PLAUSIBLE
from katanad.drivers.kni.errors import KniConfigError
from katanad.interchange.params import write_parameters
from katanad.kinematics.model import INDEX, NOMINAL, PAPER_TABLE2, parameters_from_mapping
from katanad.protocols import katana450

STOCK = katana450.stock_config()
WHERE = "katana450.cfg"


# -- an independent reader, from the facts of the format ------------------------------------


def kni_value_span(data: bytes, section: str, subsection: str, key: str) -> tuple[int, int]:
    """Where the value KNI reads for ``key`` lies in ``data``: from the top, the first line equal
    to the section header, after it the first equal to the sub-section header, after that the
    first starting with the key; a line is compared up to its first CR; the value lies between
    the first two double quotes after the first '=', and a ';' follows it."""
    lines = data.split(b"\n")
    starts = [0]
    for line in lines:
        starts.append(starts[-1] + len(line) + 1)

    def find(first: int, matches: Callable[[bytes], bool]) -> int:
        for index in range(first, len(lines)):
            if matches(lines[index].split(b"\r")[0]):
                return index
        raise AssertionError(f"KNI would search for ever for {section} {subsection} {key}")

    at_section = find(0, lambda line: line == section.encode())
    at_subsection = find(at_section + 1, lambda line: line == subsection.encode())
    at_key = find(at_subsection + 1, lambda line: line.startswith(key.encode()))
    line = lines[at_key].split(b"\r")[0]
    opening = line.index(b'"', line.index(b"=") + 1)
    closing = line.index(b'"', opening + 1)
    assert b";" in line[closing + 1 :], line
    return starts[at_key] + opening + 1, starts[at_key] + closing


def kni_value(data: bytes, section: str, subsection: str, key: str) -> str:
    start, end = kni_value_span(data, section, subsection, key)
    return data[start:end].decode("ascii")


def kni_block_of(data: bytes, section: str, subsection: str, key: str) -> tuple[str, str]:
    """The last section header and the last header of any kind before the line KNI reads."""
    start, _ = kni_value_span(data, section, subsection, key)
    headers = [line.split(b"\r")[0] for line in data[:start].split(b"\n") if line.startswith(b"[")]
    sections = [
        h for h in headers if re.fullmatch(rb"\[(KATANA|ENDEFFECTOR|(MOT|SCT)\[\d+\])\]", h)
    ]
    return sections[-1].decode(), headers[-1].decode()


def line_number(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def replace_line(data: bytes, section: str, subsection: str, key: str, new: bytes) -> bytes:
    """``data`` with the whole line KNI reads for ``key`` replaced by ``new``."""
    start, _ = kni_value_span(data, section, subsection, key)
    line_start = data.rfind(b"\n", 0, start) + 1
    line_end = data.index(b"\n", start)
    return data[:line_start] + new + data[line_end:]


def mot(joint: int) -> str:
    return f"[MOT[{joint - 1}]]"


def raises_config_error(data: bytes) -> KniConfigError:
    with pytest.raises(KniConfigError) as caught:
        kcfg.parse_config(data, WHERE)
    return caught.value


# -- the stock file --------------------------------------------------------------------------


def readme_encoder_table() -> dict[int, tuple[int, int, float, float, int]]:
    """The encoder-mapping table of protocols/katana450/README.md, by joint."""
    readme = (Path(katana450.__file__).parent / "README.md").read_text(encoding="utf-8")
    section = readme.split("## Encoder mapping", 1)[1].split("\n## ", 1)[0]
    table: dict[int, tuple[int, int, float, float, int]] = {}
    for row in section.splitlines():
        cells = [cell.strip() for cell in row.strip().strip("|").split("|")]
        if cells and cells[0].isdigit():
            joint, offset, per_cycle, angle_offset, angle_range, direction = cells[:6]
            sign = {"+": 1, "-": -1}[direction]
            table[int(joint)] = (
                int(offset),
                int(per_cycle),
                float(angle_offset),
                float(angle_range),
                sign,
            )
    assert sorted(table) == [1, 2, 3, 4, 5]
    return table


def test_the_stock_file_gives_the_readme_encoder_mapping_table() -> None:
    config = kcfg.parse_config(STOCK, WHERE)
    for joint, (
        offset,
        per_cycle,
        angle_offset,
        angle_range,
        sign,
    ) in readme_encoder_table().items():
        assert config.motors[joint] == kcfg.MotorInit(
            offset, per_cycle, angle_offset, angle_range, sign
        )


def test_the_stock_file_gives_the_6m90a_g_segment_lengths() -> None:
    assert kcfg.parse_config(STOCK, WHERE).segments_mm == (190.0, 139.0, 147.3, 150.5)


def test_the_stock_calibration_searches_each_stop_and_stays_there() -> None:
    config = kcfg.parse_config(STOCK, WHERE)
    for joint, motor in config.motors.items():
        assert config.encoder_position_after[joint] == motor.encoder_offset
        far_end = motor.encoder_offset - motor.rotation_direction * int(
            motor.encoders_per_cycle * motor.angle_range_deg / 360
        )
        # The stop is encoderOffset: the search runs from the range's far end towards it.
        towards = "DIR_POSITIVE" if motor.encoder_offset > far_end else "DIR_NEGATIVE"
        assert kni_value(STOCK, mot(joint), "[CALIBRATION]", "dir") == towards
    orders = sorted(
        int(kni_value(STOCK, f"[MOT[{m}]]", "[CALIBRATION]", "order")) for m in range(6)
    )
    assert orders == [0, 1, 2, 3, 4, 5]


#: Every key KNI 4.3's CKatana::create reads (kmlFactories.cpp's get* functions), per block.
KNI_KEYS = {
    ("[KATANA]", "[GENERAL]"): ["addr", "modelName", "motcnt", "sctcnt", "type", "kinematics"],
    ("[KATANA]", "[GRIPPER]"): ["isPresent", "openEncoders", "closeEncoders"],
    **{
        (f"[MOT[{m}]]", sub): keys
        for m in range(6)
        for sub, keys in {
            "[GENERAL]": ["slvID"],
            "[INIT]": [
                "encodersPerCycle",
                "encoderOffset",
                "rotationDirection",
                "angleOffset",
                "angleRange",
            ],
            "[CALIBRATION]": ["enable", "order", "dir", "mcf", "encoderPositionAfter"],
            "[DYNAMIC]": [
                "maxaccel",
                "maxdecel",
                "minpos",
                "maxpspeed",
                "maxnspeed",
                "maxcurr",
                "maxaccel_nmp",
                "maxpspeed_nmp",
                "maxnspeed_nmp",
                "maxcurr_nmp",
            ],
            "[STATIC]": [
                "maxppwm",
                "maxnpwm",
                "kP",
                "kI",
                "kD",
                "kARW",
                "kP_speed",
                "kI_speed",
                "kD_speed",
                "maxppwm_nmp",
                "maxnpwm_nmp",
                "kspeed_nmp",
                "kpos_nmp",
                "kI_nmp",
                "crash_limit_nmp",
                "crash_limit_lin_nmp",
            ],
        }.items()
    },
    ("[SCT[0]]", "[GENERAL]"): ["ctrlID", "sens_res", "sens_count"],
    ("[ENDEFFECTOR]", "[GENERAL]"): ["segment1", "segment2", "segment3", "segment4"],
}


def test_the_stock_file_has_every_key_kni_reads_in_its_own_block() -> None:
    for (section, subsection), keys in KNI_KEYS.items():
        for key in keys:
            assert kni_block_of(STOCK, section, subsection, key) == (section, subsection), key
            assert kcfg.read_entry(STOCK, section, subsection, key, WHERE) == kni_value(
                STOCK, section, subsection, key
            )
    general = {
        key: kni_value(STOCK, "[KATANA]", "[GENERAL]", key)
        for key in KNI_KEYS[("[KATANA]", "[GENERAL]")]
    }
    assert general == {
        "addr": "24",
        "modelName": "Katana6M90A_G",
        "motcnt": "6",
        "sctcnt": "1",
        "type": "450",
        "kinematics": "RobAnaGuess",
    }
    for m in range(6):
        assert kni_value(STOCK, f"[MOT[{m}]]", "[GENERAL]", "slvID") == str(m + 1)
        assert kni_value(STOCK, f"[MOT[{m}]]", "[CALIBRATION]", "enable") == "TRUE"
        assert kni_value(STOCK, f"[MOT[{m}]]", "[CALIBRATION]", "mcf") == "MCF_FREEZE"


def test_the_stock_file_is_the_package_data_written_for_katanad() -> None:
    assert katana450.KNI_CONFIG.read_bytes() == STOCK
    assert b"Written for katanad" in STOCK.split(b"\n[")[0]
    assert all(len(line) <= 255 for line in STOCK.split(b"\n"))
    assert STOCK.endswith(b";\n")


# -- reading as KNI reads ------------------------------------------------------------------


def test_a_duplicate_key_later_in_the_sub_section_is_not_read() -> None:
    data = replace_line(
        STOCK,
        mot(2),
        "[INIT]",
        "angleRange",
        b'angleRange           = "-132";\nangleOffset          = "99";',
    )
    assert kcfg.parse_config(data, WHERE).motors[2].angle_offset_deg == 124.25


def test_a_second_section_of_the_same_name_is_not_read() -> None:
    later = b'[MOT[1]]\n\n[INIT]\nangleOffset = "99";\nencoderOffset = "0";\n'
    data = STOCK + later
    config = kcfg.parse_config(data, WHERE)
    assert config.motors[2].angle_offset_deg == 124.25
    assert config.motors[2].encoder_offset == -31000
    rewritten = kcfg.rewrite_config(data, {2: 120.0}, {}, WHERE)
    assert rewritten.endswith(later)
    assert kcfg.parse_config(rewritten, WHERE).motors[2].angle_offset_deg == 120.0


def test_a_line_that_starts_with_the_key_is_read_first_as_kni_compares_prefixes() -> None:
    data = replace_line(
        STOCK,
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffsetOld = "120.5";\nangleOffset = "124.25";',
    )
    assert kni_value(data, mot(2), "[INIT]", "angleOffset") == "120.5"
    assert kcfg.parse_config(data, WHERE).motors[2].angle_offset_deg == 120.5


def test_an_indented_key_or_a_header_with_a_trailing_blank_is_not_kni_s() -> None:
    data = replace_line(
        STOCK, mot(2), "[INIT]", "angleOffset", b'  angleOffset = "1.5";\nangleOffset = "124.25";'
    )
    assert kcfg.parse_config(data, WHERE).motors[2].angle_offset_deg == 124.25
    start, _ = kni_value_span(STOCK, mot(2), "[INIT]", "encoderOffset")
    header = STOCK.rfind(b"[INIT]\n", 0, start)
    blank_after = STOCK[:header] + b"[INIT] \n" + STOCK[header + len(b"[INIT]\n") :]
    error = raises_config_error(blank_after)
    assert "[MOT[1]] [INIT] encoderOffset" in str(error)
    assert "the section has no line [INIT]" in str(error)


def test_a_key_present_only_in_a_later_motor_s_section_is_not_found() -> None:
    data = replace_line(STOCK, mot(2), "[INIT]", "angleOffset", b"# angleOffset moved away")
    kni_reads = line_number(data, kni_value_span(data, mot(2), "[INIT]", "angleOffset")[0])
    assert kni_block_of(data, mot(2), "[INIT]", "angleOffset") == ("[MOT[2]]", "[INIT]")
    init_header = line_number(data, data.index(b"[INIT]", data.index(b"[MOT[1]]")))
    error = raises_config_error(data)
    assert str(error) == (
        f"{WHERE}, line {init_header}: [MOT[1]] [INIT] angleOffset: no line of the sub-section "
        f"starts with 'angleOffset' (KNI would read line {kni_reads}, in [MOT[2]] [INIT])"
    )
    assert (error.line, error.section, error.subsection, error.key) == (
        init_header,
        "[MOT[1]]",
        "[INIT]",
        "angleOffset",
    )


def test_a_key_present_only_in_an_earlier_section_is_not_found() -> None:
    data = replace_line(STOCK, "[ENDEFFECTOR]", "[GENERAL]", "segment4", b"# no segment4")
    data = replace_line(data, "[KATANA]", "[GENERAL]", "addr", b'addr = "24";\nsegment4 = "150.5";')
    general = line_number(data, data.index(b"[GENERAL]", data.index(b"[ENDEFFECTOR]")))
    assert str(raises_config_error(data)) == (
        f"{WHERE}, line {general}: [ENDEFFECTOR] [GENERAL] segment4: no line of the "
        "sub-section starts with 'segment4'"
    )


def test_a_sub_section_present_only_in_a_later_motor_s_section_is_not_found() -> None:
    section = STOCK.index(b"[MOT[1]]\n")
    header = STOCK.index(b"[CALIBRATION]\n", section)
    data = STOCK[:header] + b"[CALIBRATON]\n" + STOCK[header + len(b"[CALIBRATION]\n") :]
    kni_takes = line_number(data, data.index(b"[CALIBRATION]\n", header))
    assert str(raises_config_error(data)) == (
        f"{WHERE}, line {line_number(data, section)}: [MOT[1]] [CALIBRATION] "
        "encoderPositionAfter: the section has no line [CALIBRATION] "
        f"(KNI would take line {kni_takes}, in [MOT[2]] [CALIBRATION])"
    )


def test_a_crlf_file_reads_the_same_and_stays_crlf_when_rewritten() -> None:
    crlf = STOCK.replace(b"\n", b"\r\n")
    assert kcfg.parse_config(crlf, WHERE) == kcfg.parse_config(STOCK, WHERE)
    rewritten = kcfg.rewrite_config(crlf, {1: 6.7, 3: 52.125}, {2: 139.5}, WHERE)
    assert rewritten.count(b"\r\n") == rewritten.count(b"\n") == crlf.count(b"\n")
    assert rewritten.replace(b"\r\n", b"\n") == kcfg.rewrite_config(
        STOCK, {1: 6.7, 3: 52.125}, {2: 139.5}, WHERE
    )
    config = kcfg.parse_config(rewritten, WHERE)
    assert (config.motors[1].angle_offset_deg, config.motors[3].angle_offset_deg) == (6.7, 52.125)
    assert config.segments_mm[1] == 139.5


# -- rewriting ------------------------------------------------------------------------------


def written_keys(
    angles: dict[int, float], segments: dict[int, float]
) -> list[tuple[str, str, str]]:
    keys = [(mot(j), "[INIT]", "angleOffset") for j in angles]
    return keys + [("[ENDEFFECTOR]", "[GENERAL]", f"segment{s}") for s in segments]


def test_a_rewrite_changes_only_the_value_bytes_of_the_keys_written() -> None:
    angles = {1: -3.25, 2: 124.651234567, 4: 63.75, 5: 8.5}  # joint 5: the same value
    segments = {1: 190.25, 3: 147.0000001}
    rewritten = kcfg.rewrite_config(STOCK, angles, segments, WHERE)
    keys = written_keys(angles, segments)
    # Splice each key's value, as the independent reader finds it in the result, into the
    # original at the span it finds there: the result must be exactly that.
    spliced = STOCK
    for key in sorted(keys, key=lambda k: kni_value_span(STOCK, *k)[0], reverse=True):
        start, end = kni_value_span(STOCK, *key)
        spliced = spliced[:start] + kni_value(rewritten, *key).encode() + spliced[end:]
    assert rewritten == spliced
    assert kni_value(rewritten, mot(5), "[INIT]", "angleOffset") == "8.5"  # text kept
    assert kni_value(rewritten, mot(2), "[INIT]", "angleOffset") == "124.651234567"
    assert kni_value(rewritten, mot(1), "[INIT]", "angleOffset") == "-3.25"
    assert kni_value(rewritten, "[ENDEFFECTOR]", "[GENERAL]", "segment3") == "147.0000001"


def test_a_rewrite_of_the_values_the_file_holds_is_byte_identical() -> None:
    config = kcfg.parse_config(STOCK, WHERE)
    angles = {j: m.angle_offset_deg for j, m in config.motors.items()}
    segments = dict(enumerate(config.segments_mm, start=1))
    assert kcfg.rewrite_config(STOCK, angles, segments, WHERE) == STOCK
    # Text that reads as the same number is kept too: "339.0" is not rewritten "339".
    odd = replace_line(STOCK, mot(1), "[INIT]", "angleOffset", b'angleOffset="6.650"  ;; # x')
    odd = odd.replace(b"\n", b"\r\n") + b"trailing bytes, no newline"
    assert kcfg.rewrite_config(odd, {1: 6.65}, {4: 150.5}, WHERE) == odd


def stock_segment(segment: int) -> float:
    return kcfg.parse_config(STOCK, WHERE).segments_mm[segment - 1]


@settings(max_examples=60, deadline=None)
@given(
    # Anywhere in the plausibility band: the stock value +- 10 (deg, mm); segment4 up to 500 mm.
    angle_steps=st.dictionaries(st.integers(1, 5), st.floats(-10, 10)),
    segment_steps=st.dictionaries(st.integers(1, 3), st.floats(-10, 10)),
    segment4=st.none() | st.floats(1e-6, 500),
)
def test_rewritten_values_read_back_and_the_independent_reader_agrees(
    angle_steps: dict[int, float], segment_steps: dict[int, float], segment4: float | None
) -> None:
    band = PLAUSIBLE.joints
    angles = {j: band[j].angle_offset_deg + step for j, step in angle_steps.items()}
    segments = {s: stock_segment(s) + step for s, step in segment_steps.items()}
    if segment4 is not None:
        segments[4] = segment4
    rewritten = kcfg.rewrite_config(STOCK, angles, segments, WHERE)
    config = kcfg.parse_config(rewritten, WHERE)
    for joint, value in angles.items():
        assert abs(config.motors[joint].angle_offset_deg - value) <= 1e-9
    for segment, value in segments.items():
        assert abs(config.segments_mm[segment - 1] - value) <= 1e-9
    # The independent reader reads every value katanad reads, and the same numbers.
    for joint, motor in config.motors.items():
        read = float(kni_value(rewritten, mot(joint), "[INIT]", "angleOffset"))
        assert read == motor.angle_offset_deg
        assert (
            int(kni_value(rewritten, mot(joint), "[INIT]", "encoderOffset")) == motor.encoder_offset
        )
    for segment in kcfg.SEGMENTS:
        read = float(kni_value(rewritten, "[ENDEFFECTOR]", "[GENERAL]", f"segment{segment}"))
        assert read == config.segments_mm[segment - 1]
    assert rewritten.count(b"\n") == STOCK.count(b"\n")


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (-0.0, "0"),
        (-1e-12, "0"),
        (1e-12, "0"),
        (124.25, "124.25"),
        (190.0, "190"),
        (1 / 3, "0.333333333"),
        (-179.9999999996, "-180"),
        (-0.000000001, "-0.000000001"),
    ],
)
def test_values_are_written_readably_and_never_as_minus_zero(value: float, text: str) -> None:
    assert kcfg.format_value(value) == text
    # Written into the joint whose plausibility band takes it (190 and -180 fit none).
    joint = next(
        (
            j
            for j, band in PLAUSIBLE.joints.items()
            if abs(value - band.angle_offset_deg) <= band.angle_offset_band_deg
        ),
        None,
    )
    if joint is not None:
        rewritten = kcfg.rewrite_config(STOCK, {joint: value}, {}, WHERE)
        assert kni_value(rewritten, mot(joint), "[INIT]", "angleOffset") == text


# -- refusals -------------------------------------------------------------------------------


def with_value(section: str, subsection: str, key: str, line: bytes) -> tuple[bytes, int]:
    """The stock file with the line KNI reads for ``key`` replaced, and that line's number."""
    start, _ = kni_value_span(STOCK, section, subsection, key)
    return replace_line(STOCK, section, subsection, key, line), line_number(STOCK, start)


BAD_VALUES = {
    "no quotes": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b"angleOffset = 124.25;",
        "no value in double quotes",
    ),
    "no closing quote": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "124.25;',
        "no closing double quote",
    ),
    "no semicolon": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "124.25" # x',
        "no ';' after the value",
    ),
    "no equals sign": (mot(2), "[INIT]", "angleOffset", b'angleOffset "124.25";', "no '=' in"),
    "not a number": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "12x";',
        '"12x" is not a decimal number',
    ),
    "infinity": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "inf";',
        '"inf" is not a decimal number',
    ),
    "beyond a double": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "1e999";',
        '"1e999" does not fit a double',
    ),
    "empty": (mot(2), "[INIT]", "angleOffset", b'angleOffset = "";', '"" is not a decimal number'),
    "fractional count": (
        mot(1),
        "[INIT]",
        "encoderOffset",
        b'encoderOffset = "31000.5";',
        '"31000.5" is not an integer',
    ),
    "offset beyond 16 bits": (
        mot(1),
        "[INIT]",
        "encoderOffset",
        b'encoderOffset = "40000";',
        "40000 does not fit KNI's signed 16-bit positions (-32768 .. 32767)",
    ),
    "position after beyond 16 bits": (
        mot(3),
        "[CALIBRATION]",
        "encoderPositionAfter",
        b'encoderPositionAfter = "-32769";',
        "-32769 does not fit KNI's signed 16-bit positions",
    ),
    "range end beyond 16 bits": (
        mot(2),
        "[INIT]",
        "angleRange",
        b'angleRange = "-400";',
        "the joint's range ends at count 74528, outside KNI's signed 16-bit positions",
    ),
    "misspelt direction": (
        mot(4),
        "[INIT]",
        "rotationDirection",
        b'rotationDirection = "DIR_POSITVE";',
        '"DIR_POSITVE" is neither "DIR_POSITIVE" nor "DIR_NEGATIVE"',
    ),
    "numeric direction": (
        mot(4),
        "[INIT]",
        "rotationDirection",
        b'rotationDirection = "1";',
        '"1" is neither "DIR_POSITIVE" nor "DIR_NEGATIVE"',
    ),
    "zero encoders per cycle": (
        mot(5),
        "[INIT]",
        "encodersPerCycle",
        b'encodersPerCycle = "0";',
        "0 encoders per cycle: they must be positive",
    ),
    "negative segment": (
        "[ENDEFFECTOR]",
        "[GENERAL]",
        "segment1",
        b'segment1 = "-190";',
        '"-190": a segment length must be positive',
    ),
    # The plausibility band (issue 27): values KNI reads, which no Katana 450 has.
    "segment beyond any arm": (
        "[ENDEFFECTOR]",
        "[GENERAL]",
        "segment1",
        b'segment1 = "1e300";',
        "\"1e300\" mm: a Katana 450's segment1 is 190 +- 10 mm (katanad's plausibility band)",
    ),
    "segment a unit slip": (
        "[ENDEFFECTOR]",
        "[GENERAL]",
        "segment2",
        b'segment2 = "1e-12";',
        '"1e-12" mm: a Katana 450\'s segment2 is 139 +- 10 mm',
    ),
    "tool beyond any arm": (
        "[ENDEFFECTOR]",
        "[GENERAL]",
        "segment4",
        b'segment4 = "500.001";',
        "a Katana 450 carries no tool longer than 500 mm",
    ),
    "angle offset beyond any zero": (
        mot(2),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "1e308";',
        "\"1e308\" deg: a Katana 450's joint 2's KNI angle at its stop (its zero, however "
        "recalibrated) is 124.25 +- 10 deg",
    ),
    "angle offset just beyond the band": (
        mot(4),
        "[INIT]",
        "angleOffset",
        b'angleOffset = "73.51";',
        "is 63.5 +- 10 deg",
    ),
    "no range": (
        mot(1),
        "[INIT]",
        "angleRange",
        b'angleRange = "0";',
        '"0" deg: a Katana 450\'s joint 1 turns from stop to stop over 339 +- 5 deg',
    ),
    "range short of the far stop": (
        mot(2),
        "[INIT]",
        "angleRange",
        b'angleRange = "-120";',
        "joint 2 turns from stop to stop over -132 +- 5 deg",
    ),
    "another gear": (
        mot(5),
        "[INIT]",
        "encodersPerCycle",
        b'encodersPerCycle = "1";',
        "1 encoders per cycle: a Katana 450's joint 5 has 51200 (its encoder and gear ratio",
    ),
    "motor mounted the other way": (
        mot(3),
        "[INIT]",
        "rotationDirection",
        b'rotationDirection = "DIR_POSITIVE";',
        '"DIR_POSITIVE": a Katana 450\'s joint 3 is DIR_NEGATIVE (how its motor is mounted',
    ),
    "calibration leaving the range": (
        mot(1),
        "[CALIBRATION]",
        "encoderPositionAfter",
        b'encoderPositionAfter = "31001";',
        "31001 is outside the joint's encoder range -17213 .. 31000",
    ),
}


@pytest.mark.parametrize(
    ("section", "subsection", "key", "line", "problem"), BAD_VALUES.values(), ids=BAD_VALUES.keys()
)
def test_a_bad_value_is_refused_naming_file_line_section_and_key(
    section: str, subsection: str, key: str, line: bytes, problem: str
) -> None:
    data, number = with_value(section, subsection, key, line)
    error = raises_config_error(data)
    assert str(error).startswith(f"{WHERE}, line {number}: {section} {subsection} {key}: ")
    assert problem in str(error)
    assert (error.where, error.line, error.key) == (WHERE, number, key)


def test_the_plausibility_band_takes_its_edges_and_the_stock_file() -> None:
    band = PLAUSIBLE
    config = kcfg.parse_config(STOCK, WHERE)
    for joint, motor in config.motors.items():
        stock = band.joints[joint]
        assert (motor.encoders_per_cycle, motor.rotation_direction) == (
            stock.encoders_per_cycle,
            stock.rotation_direction,
        )
        assert (motor.angle_offset_deg, motor.angle_range_deg) == (
            stock.angle_offset_deg,
            stock.angle_range_deg,
        )
    assert config.segments_mm[:3] == band.segments_mm
    edges = kcfg.rewrite_config(STOCK, {2: 134.25, 3: 42.7}, {1: 200.0, 2: 129.0, 4: 500.0}, WHERE)
    assert kcfg.parse_config(edges, WHERE).segments_mm == (200.0, 129.0, 147.3, 500.0)
    for joint, sign in ((1, 1), (2, -1)):
        text = kni_value(STOCK, mot(joint), "[INIT]", "angleRange")
        wider = float(text) + sign * 5  # the far stop 5 deg further out
        data = replace_line(
            STOCK, mot(joint), "[INIT]", "angleRange", f'angleRange = "{wider:g}";'.encode()
        )
        assert kcfg.parse_config(data, WHERE).motors[joint].angle_range_deg == wider


def test_a_rewrite_refuses_to_write_a_value_outside_the_band() -> None:
    with pytest.raises(KniConfigError, match=re.escape('angleOffset: "134.26" deg')):
        kcfg.rewrite_config(STOCK, {2: 134.26}, {}, WHERE)
    with pytest.raises(KniConfigError, match=re.escape('segment3: "157.31" mm')):
        kcfg.rewrite_config(STOCK, {}, {3: 157.31}, WHERE)


def test_a_missing_section_is_refused_where_kni_would_search_for_ever() -> None:
    data = STOCK.replace(b"[MOT[2]]\n", b"[MOT[7]]\n")
    assert str(raises_config_error(data)) == (
        f"{WHERE}: [MOT[2]] [INIT] encoderOffset: no line [MOT[2]] "
        "(KNI would search past the end of the file for ever)"
    )


def test_a_last_line_without_a_newline_is_refused_as_kni_reports_it_missing() -> None:
    data = STOCK.rstrip(b"\n")
    number = data.count(b"\n") + 1
    assert str(raises_config_error(data)) == (
        f"{WHERE}, line {number}: [ENDEFFECTOR] [GENERAL] segment4: no newline ends the "
        "file's last line: KNI reports it missing"
    )
    assert kcfg.parse_config(STOCK + b"# a last comment, no newline", WHERE)


def test_a_line_over_255_bytes_before_a_line_kni_reads_is_refused() -> None:
    at = STOCK.index(b"[ENDEFFECTOR]")
    data = STOCK[:at] + b"#" * 256 + b"\n" + STOCK[at:]
    error = raises_config_error(data)
    assert error.line == line_number(data, at)
    assert "the line is 256 bytes long: KNI reads at most 255 bytes" in str(error)
    assert kcfg.parse_config(STOCK[:at] + b"#" * 255 + b"\n" + STOCK[at:], WHERE)
    assert kcfg.parse_config(STOCK + b"#" * 300 + b"\n", WHERE)  # after every line KNI reads


def test_a_rewrite_refuses_what_it_cannot_write() -> None:
    cases: list[tuple[dict[int, float], dict[int, float], str]] = [
        ({6: 1.0}, {}, f"{WHERE}: no joint 6 to write an angleOffset for (1-5)"),
        ({}, {5: 1.0}, f"{WHERE}: no segment5 to write (segment1-segment4)"),
        ({2: math.nan}, {}, "[MOT[1]] [INIT] angleOffset: refusing to write nan"),
        ({}, {1: 0.0}, "[ENDEFFECTOR] [GENERAL] segment1: refusing to write 0.0"),
        ({2: 1e300}, {}, "over KNI's 255"),
    ]
    for angles, segments, message in cases:
        with pytest.raises(KniConfigError, match=re.escape(message)):
            kcfg.rewrite_config(STOCK, angles, segments, WHERE)
    broken = STOCK.replace(b"[MOT[2]]\n", b"[MOT[7]]\n")
    with pytest.raises(KniConfigError, match=re.escape("no line [MOT[2]]")):
        kcfg.rewrite_config(broken, {1: 6.7}, {}, WHERE)


def test_kni_config_writes_a_parameter_files_zeros_and_segments_into_a_copy(
    tmp_path: Path,
) -> None:
    params = parameters_from_mapping(PAPER_TABLE2)
    write_parameters(tmp_path / "p.yaml", params, {})
    base = tmp_path / "arm.cfg"
    base.write_bytes(STOCK)
    done = run_katanad(
        "kni-config",
        str(tmp_path / "p.yaml"),
        "--base",
        str(base),
        "--out",
        str(tmp_path / "n.cfg"),
    )
    assert done.returncode == 0, done.stderr
    assert base.read_bytes() == STOCK  # the base is never touched
    old = kcfg.parse_config(STOCK, "stock")
    new = kcfg.parse_config((tmp_path / "n.cfg").read_bytes(), "new")
    # KNI's angle turns against the model's on joints 4 and 5 (q = 90 - K): their zero errors
    # enter the angleOffsets negated.
    for j, sign in zip(range(1, 6), (1, 1, 1, -1, -1), strict=True):
        error = params[INDEX[f"theta{j}"]] - NOMINAL[INDEX[f"theta{j}"]]
        assert new.motors[j].angle_offset_deg == pytest.approx(
            old.motors[j].angle_offset_deg + sign * error, abs=1e-9
        )
    assert new.segments_mm[:3] == pytest.approx([190.003, 139.01, 147.302], abs=1e-9)
    same = run_katanad(
        "kni-config", str(tmp_path / "p.yaml"), "--base", str(base), "--out", str(base)
    )
    assert same.returncode == 2 and "the same file as --base" in same.stderr
