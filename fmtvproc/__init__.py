"""fmtvproc: proving-ground campaign processing for heavy trucks.

CAN logs, data-logger channels and weather in; road load, engine fuel map and shift schedule out; a vehicle
simulation correlated to the measurements. See README.md and DESIGN.md (shared) for the outside contract.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fmtvproc")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
