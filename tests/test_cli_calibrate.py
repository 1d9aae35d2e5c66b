"""``katanad calibrate`` and ``katanad influence`` run as real subprocesses."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pytest
import yaml
from cli import run_katanad
from stock_arm import random_joints

from katanad.calibration.problem import Measurements
from katanad.interchange.csv import write_measurements
from katanad.interchange.params import read_parameters
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import PARAMETER_NAMES


@pytest.fixture(scope="module")
def csv_file(
    tmp_path_factory: pytest.TempPathFactory, simulated: tuple[Measurements, Measurements]
) -> Path:
    calibration, validation = simulated
    rows = Measurements(
        np.vstack([calibration.q_deg, validation.q_deg]),
        np.vstack([calibration.position_mm, validation.position_mm]),
        None,
        tuple(f"p{i}" for i in range(len(calibration) + len(validation))),
    )
    path = tmp_path_factory.mktemp("csv") / "poses.csv"
    write_measurements(path, rows, ("calib",) * len(calibration) + ("valid",) * len(validation))
    return path


def test_calibrate_json_has_the_documented_shape(csv_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "params.yaml"
    done = run_katanad("calibrate", str(csv_file), "--json", "--out", str(out))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["method"] == "lm"
    assert list(report["parameters"]) == list(PARAMETER_NAMES)
    assert set(report["identified"]) | set(report["fixed"]) == set(PARAMETER_NAMES)
    assert "alpha5" in report["fixed"] and "d5" in report["identified"]
    assert set(report["std_errors"]) == set(report["identified"])
    validation = report["validation"]
    assert validation["poses"] == 60  # the split column held these out
    assert set(validation["before"]) >= {"dx", "dy", "dz", "dp"}
    assert validation["after"]["dp"] < 0.1 * validation["before"]["dp"]
    assert {"rank", "condition", "O1", "O2", "O3", "O4", "O5"} <= set(report["observability"])
    written = read_parameters(out)
    np.testing.assert_allclose(
        written, [report["parameters"][n] for n in PARAMETER_NAMES], atol=1e-8
    )


def test_calibrate_all_methods_prints_the_paper_tables(csv_file: Path) -> None:
    done = run_katanad("calibrate", str(csv_file), "--method", "all")
    assert done.returncode == 0, done.stderr
    text = done.stdout
    for heading in (
        "[lm] identified parameters",
        "[standard]",
        "[influence]",
        "held-out validation",
    ):
        assert heading in text
    table = text[text.index("held-out validation") :].splitlines()
    assert table[1].split() == ["pose", "parameter", "before", "lm", "standard", "influence"]
    assert table[5].startswith("|dP| mm")


def test_holdout_fraction_overrides_the_split_column(csv_file: Path) -> None:
    done = run_katanad("calibrate", str(csv_file), "--holdout", "0.25", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["validation"]["poses"] == round(0.25 * 178)


def _bad(tmp_path: Path, text: str) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "bad.csv"
    path.write_text(text, encoding="utf-8")
    return run_katanad("calibrate", str(path))


SVG = "{http://www.w3.org/2000/svg}"

GOOD_ROW = "10,20,30,-40,50,300,-200,100"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("q1,q2,q3,q4,q5,x,y\n1,2,3,4,5,6,7\n", "row 1 (header): missing column(s) z"),
        (
            f"q1,q2,q3,q4,q5,x,y,z\n{GOOD_ROW}\n10,abc,30,40,50,1,2,3\n",
            "row 3, column q2: expected a number, got 'abc'",
        ),
        (f"q1,q2,q3,q4,q5,x,y,z\n{GOOD_ROW}\n10,20,30,40,50,1,2\n", "row 3: 7 cells, header has 8"),
        (
            "q1,q2,q3,q4,q5,x,y,z\n10,-45,30,-40,50,1,2,3\n",
            "row 2, column q2: -45 deg is outside the joint limits [-7.75, 124.25]",
        ),
        (f"q1,q2,q3,q4,q5,x,y,z\n{GOOD_ROW}\n" * 1, "fewer poses than"),
        ("q1,q2,q3,q4,q5,x,y,z\n", "no data rows after the header"),
        (
            f"q1,q2,q3,q4,q5,x,y,z,split\n{GOOD_ROW},train\n",
            "row 2, column split: expected calib or valid, got 'train'",
        ),
        (
            "q1,q2,q3,q4,q5,x,y,z\n10,20,30,40,nan,1,2,3\n",
            "row 2, column q5: expected a finite number",
        ),
        (
            "q1;q2;q3;q4;q5;x;y;z\n10;20;30;40;50;1;2;3\n",
            "row 1 (header): the columns are separated by semicolons; katanad reads comma-separated",
        ),
        (
            "q1,q2,q3,q4,q5,x,y,z,pose_id\n" + f"{GOOD_ROW},a\n{GOOD_ROW},b\n{GOOD_ROW},a\n",
            "column pose_id: duplicated id(s) a",
        ),
    ],
)
def test_bad_csv_is_refused_with_file_row_and_column(
    tmp_path: Path, text: str, message: str
) -> None:
    done = _bad(tmp_path, text)
    assert done.returncode == 2
    assert message in done.stderr
    assert "bad.csv" in done.stderr
    assert "Traceback" not in done.stderr


def test_missing_file_and_bad_options_are_refused(tmp_path: Path, csv_file: Path) -> None:
    missing = run_katanad("calibrate", str(tmp_path / "nope.csv"))
    assert missing.returncode == 2 and "nope.csv: cannot read" in missing.stderr
    unknown = run_katanad("calibrate", str(csv_file), "--parameters", "theta2,thetta3")
    assert unknown.returncode == 2 and "thetta3" in unknown.stderr
    method = run_katanad("calibrate", str(csv_file), "--method", "magic")
    assert method.returncode == 2 and "invalid choice" in method.stderr
    for done in (missing, unknown, method):
        assert "Traceback" not in done.stderr


def test_a_spreadsheet_byte_order_mark_is_not_part_of_the_header(
    tmp_path: Path, csv_file: Path
) -> None:
    marked = tmp_path / "excel.csv"
    marked.write_bytes(b"\xef\xbb\xbf" + csv_file.read_bytes())
    plain = run_katanad("calibrate", str(csv_file), "--json")
    done = run_katanad("calibrate", str(marked), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["parameters"] == json.loads(plain.stdout)["parameters"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--method", "influence", "--gain", "nan"], "--gain: the paper's C is a step fraction"),
        (["--method", "influence", "--gain", "inf"], "--gain: the paper's C is a step fraction"),
        (["--method", "influence", "--gain", "0"], "--gain: the paper's C is a step fraction"),
        (["--method", "standard", "--tolerance", "nan"], "--tolerance: expected a finite"),
        (["--parameters", "a2,a2"], "--parameters: a2 named more than once"),
        (["--parameters", "theta2,a2,theta2,a2"], "--parameters: theta2, a2 named more than once"),
    ],
)
def test_bad_numeric_and_repeated_options_are_refused(
    csv_file: Path, options: list[str], message: str
) -> None:
    done = run_katanad("calibrate", str(csv_file), *options)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr
    assert "Traceback" not in done.stderr


def test_bad_start_parameters_file_is_refused(tmp_path: Path, csv_file: Path) -> None:
    start = tmp_path / "start.yaml"
    start.write_text(yaml.safe_dump({"parameters": {"alpha0": 0.0}}), encoding="utf-8")
    done = run_katanad("calibrate", str(csv_file), "--start", str(start))
    assert done.returncode == 2
    assert "start.yaml: parameters: missing a0" in done.stderr


def test_influence_json_and_plot(tmp_path: Path) -> None:
    plot = tmp_path / "influence.svg"
    done = run_katanad("influence", "--json", "--plot", str(plot))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["poses"] == 118
    assert list(report["influence"]) == list(PARAMETER_NAMES)
    assert report["influence"]["a2"] == pytest.approx({"mean": 0.1, "max": 0.1})
    assert report["influence"]["theta2"]["max"] > report["influence"]["theta2"]["mean"] > 0.1
    bars = ElementTree.parse(plot).getroot().findall(f".//{SVG}g[@class='bars']/{SVG}rect")
    assert len(bars) == len(PARAMETER_NAMES)


def test_influence_refuses_a_plot_it_cannot_draw_before_doing_the_work(tmp_path: Path) -> None:
    done = run_katanad("influence", "--plot", str(tmp_path / "influence.png"))
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "--plot " in done.stderr and "name a .svg file" in done.stderr
    assert done.stdout == "" and not (tmp_path / "influence.png").exists()


def test_influence_over_a_pose_csv(tmp_path: Path) -> None:
    poses = tmp_path / "poses.csv"
    poses.write_text("q1,q2,q3,q4,q5\n0,0,0,-80,0\n10,20,30,-40,50\n", encoding="utf-8")
    done = run_katanad("influence", "--poses", str(poses), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["poses"] == 2


def _measurements_csv(path: Path, q: np.ndarray, position: np.ndarray) -> Path:
    rows = Measurements(q, position, None, tuple(f"p{i}" for i in range(len(q))))
    write_measurements(path, rows, ("calib",) * len(q))
    return path


def test_measurements_that_are_not_a_katana_get_a_verdict_in_bounded_time(
    tmp_path: Path,
) -> None:
    """Issue 27, defect 12: tool positions drawn at random (no arm produced them) used to give
    parameters such as alpha0 33 deg and a2 305 mm with a 153 mm residual, exit 0; now the fit
    stops at its budget (a long fit tells its progress on stderr) and says the data is not a
    Katana's."""
    rng = np.random.default_rng(27)
    q = random_joints(rng, 2000, 0.9)
    path = _measurements_csv(tmp_path / "random.csv", q, rng.uniform(-400, 400, (2000, 3)))
    out = tmp_path / "p.yaml"
    done = run_katanad("calibrate", str(path), "--out", str(out))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "these measurements do not fit a Katana 450" in done.stderr
    assert "did not converge within its budget (100 evaluations" in done.stderr
    assert "Traceback" not in done.stderr
    assert not out.exists()


def test_a_fit_outside_the_plausibility_band_is_not_taken_for_a_katana(
    tmp_path: Path, simulated: tuple[Measurements, Measurements], table2_truth: np.ndarray
) -> None:
    """Data from an arm whose upper arm is 40 mm longer than a Katana's fits exactly, but not
    within the band a Katana 450's geometry can lie in: the verdict names the parameter."""
    calibration, _ = simulated
    other = table2_truth.copy()
    other[PARAMETER_NAMES.index("a2")] += 40.0
    position = forward_kinematics(calibration.q_deg, other).position
    path = _measurements_csv(tmp_path / "long.csv", calibration.q_deg, position)
    done = run_katanad("calibrate", str(path), "--out", str(tmp_path / "p.yaml"))
    assert done.returncode == 1, done.stdout + done.stderr
    assert "do not fit a Katana 450: a2 230 (nominal 190) outside the plausibility band" in (
        done.stderr
    )
    assert "nothing written to --out" in done.stderr and not (tmp_path / "p.yaml").exists()
    assert "[lm] identified parameters" in done.stdout  # the report is still shown
