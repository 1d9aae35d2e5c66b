"""The live view's meshes: the ``package://katana_description/...`` files the URDF names,
served through the Foxglove protocol's asset fetch from a ROS share directory (``live.assets``
in the service config, ``--live-assets`` on the command line).

Only the files the URDF names are served, looked up once when the view starts: a client's
request names a URI, never a path, so nothing else on the machine can be fetched through it
(``package://katana_description/../../etc/passwd`` is not one of them). A lab without a ROS
installation still gets the frames, and is told which meshes are missing.
"""

from __future__ import annotations

import logging
from pathlib import Path

from katanad.errors import InputError
from katanad.kinematics.katana_description import MESH_URIS

log = logging.getLogger(__name__)

#: Larger than any of katana_description's meshes (the largest is under 2 MB): a bound on what
#: one request reads into memory.
MAX_ASSET_BYTES = 64 * 1024 * 1024
PACKAGE = "package://"


def package_path(share: Path, uri: str) -> Path:
    """Where ROS finds ``package://PKG/REL`` under the share directory ``share``: ``share/PKG/REL``,
    or ``share/REL`` when ``share`` is the package's own directory."""
    package, _, relative = uri.removeprefix(PACKAGE).partition("/")
    root = share if share.name == package else share / package
    return root / relative


class MeshAssets:
    """The meshes found under ``share`` (None: no share directory, every mesh missing)."""

    def __init__(self, share: Path | None, where: str = "live.assets") -> None:
        if share is not None and not share.is_dir():
            raise InputError(f"{where} {share}: not a directory (a ROS share directory)")
        self.share = share
        self._found = {
            uri: path
            for uri in MESH_URIS
            if share is not None and (path := package_path(share, uri)).is_file()
        }

    @property
    def missing(self) -> list[str]:
        """The URDF's meshes not found, in its order."""
        return [uri for uri in MESH_URIS if uri not in self._found]

    def summary(self) -> str:
        """One line for the terminal or the log: where the meshes come from, which are missing."""
        if self.share is None:
            return (
                "live view: no mesh directory (live.assets / --live-assets): the 3D panel shows "
                "the frames; a client that resolves package://katana_description itself shows "
                "the meshes"
            )
        found = f"{len(self._found)} of {len(MESH_URIS)} meshes found under {self.share}"
        if not self.missing:
            return f"live view: {found}"
        return f"live view: {found}; missing: {', '.join(self.missing)}"

    def fetch(self, uri: str) -> bytes | None:
        """The file of ``uri``, or None (the client is told it was not found). Runs on the
        SDK's thread: never raises."""
        path = self._found.get(uri)
        if path is None:
            log.info("live view: asset %s asked for, not served", uri[:200])
            return None
        try:
            with path.open("rb") as file:
                data = file.read(MAX_ASSET_BYTES + 1)
        except OSError as exc:
            log.warning("live view: asset %s: %s", uri, exc)
            return None
        if len(data) > MAX_ASSET_BYTES:
            log.warning("live view: asset %s is over %d bytes: not served", uri, MAX_ASSET_BYTES)
            return None
        return data
