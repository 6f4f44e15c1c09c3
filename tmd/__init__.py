"""tmd: self-tuning active tuned-mass-damper toolkit.

Models of the PATO two-inertia rig, parameter loading, the rig interface (the
virtual rig and the E/BOX), identification, energy criteria and tuning. See the
README and the book's guide.

Importing ``tmd`` loads nothing but this file: ``load_params``, ``RigParams``,
``ParamsError`` and ``__version__`` are looked up when first used, so that the
command line starts at once.
"""

__all__ = ["ParamsError", "RigParams", "load_params", "__version__"]


def __getattr__(name):
    if name in ("ParamsError", "RigParams", "load_params"):
        from . import params

        return getattr(params, name)
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("tmd")
        except PackageNotFoundError:  # running from a source tree that is not installed
            value = "0+unknown"
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module 'tmd' has no attribute {name!r}")
