"""katanad: acquisition and kinematic calibration of a Neuronics Katana 450 arm."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("katanad")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+source"
