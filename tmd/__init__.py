"""tmd: self-tuning active tuned-mass-damper toolkit.

Models of the PATO two-inertia rig, parameter loading, and (growing) the rig
interface, identification, energy criteria and tuning. See the README.
"""

from importlib.metadata import PackageNotFoundError, version

from .params import ParamsError, RigParams, load_params

try:
    __version__ = version("tmd")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["ParamsError", "RigParams", "load_params", "__version__"]
