"""The live view's meshes (issue 26): which of katana_description's files a share directory
holds, and the errors for a directory that is not one. Serving them to a client is in
tests/test_service_live.py."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml
from campaign_plans import small_plan
from cli import run_katanad

from katanad.arm.ros_joints import arm_urdf
from katanad.errors import InputError
from katanad.kinematics.katana_description import MESH_URIS
from katanad.kinematics.model import NOMINAL
from katanad.live.assets import MeshAssets, package_path


def _share(root: Path, uris: tuple[str, ...]) -> Path:
    for uri in uris:
        path = root / "share" / uri.removeprefix("package://")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"solid x\nendsolid x\n")
    return root / "share"


def test_the_meshes_looked_for_are_those_the_urdf_names() -> None:
    urdf = ET.fromstring(arm_urdf(NOMINAL, "test"))
    assert [m.get("filename") for m in urdf.iter("mesh")] == list(MESH_URIS)
    assert len(set(MESH_URIS)) == 18  # 9 links, a visual and a convex mesh each


def test_a_share_directory_or_the_package_directory_itself_is_searched(tmp_path: Path) -> None:
    share = _share(tmp_path, MESH_URIS[:-2])
    for root in (share, share / "katana_description"):
        assets = MeshAssets(root)
        assert assets.missing == list(MESH_URIS[-2:])
        assert assets.fetch(MESH_URIS[0]) == b"solid x\nendsolid x\n"
        assert assets.fetch(MESH_URIS[-1]) is None
        assert f"16 of 18 meshes found under {root}; missing: {MESH_URIS[-2]}" in assets.summary()
    assert package_path(share, MESH_URIS[0]) == share / MESH_URIS[0].removeprefix("package://")


def test_without_a_share_directory_every_mesh_is_missing_and_the_summary_says_how_to_give_one() -> (
    None
):
    assets = MeshAssets(None)
    assert assets.missing == list(MESH_URIS) and assets.fetch(MESH_URIS[0]) is None
    assert "--live-assets" in assets.summary() and "frames" in assets.summary()


def test_a_mesh_larger_than_the_bound_is_not_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assets = MeshAssets(_share(tmp_path, MESH_URIS[:1]))
    monkeypatch.setattr("katanad.live.assets.MAX_ASSET_BYTES", 8)
    assert assets.fetch(MESH_URIS[0]) is None


def test_a_share_directory_that_is_not_one_is_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"--live-assets .*nowhere: not a directory"):
        MeshAssets(tmp_path / "nowhere", "--live-assets")


def _plan(tmp_path: Path) -> Path:
    plan = tmp_path / "plan.yaml"
    plan.write_text(yaml.safe_dump(small_plan().document()), encoding="utf-8")
    return plan


@pytest.mark.parametrize(
    ("live", "message"),
    [
        ([], "--live-assets {share}: only with --live"),
        (["--live", "0"], "--live-assets {share}: not a directory"),
    ],
)
def test_the_cli_refuses_live_assets_it_cannot_use_before_the_arm_moves(
    tmp_path: Path, live: list[str], message: str
) -> None:
    share = tmp_path / "nowhere"
    out = tmp_path / "out"
    args = ["run-campaign", str(_plan(tmp_path)), "--out", str(out), *live]
    done = run_katanad(*args, "--live-assets", str(share))
    assert done.returncode == 2, done.stdout + done.stderr
    assert message.format(share=share) in done.stderr and "Traceback" not in done.stderr
    assert "measuring" not in done.stdout


def test_the_service_refuses_a_live_assets_directory_that_is_not_one_at_start(
    tmp_path: Path,
) -> None:
    config = tmp_path / "katanad.yaml"
    config.write_text(
        yaml.safe_dump({"bus": {"kind": "emulator"}, "live": {"enabled": True, "assets": "x"}}),
        encoding="utf-8",
    )
    done = run_katanad("serve", "--config", str(config))
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"{config}: live.assets: {tmp_path / 'x'} is not a directory" in done.stderr


@pytest.mark.parametrize("live", [["--live", "0"], ["--live-assets", "share"]])
def test_live_options_are_refused_with_daemon_naming_the_service_s_own_view(
    tmp_path: Path, live: list[str]
) -> None:
    done = run_katanad("run-campaign", str(_plan(tmp_path)), "--daemon", *live)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "--live and --live-assets are not for --daemon" in done.stderr
    assert "Traceback" not in done.stderr
