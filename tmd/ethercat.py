"""The E/BOX over EtherCAT: kept so that ``from tmd.ethercat import ...`` goes on
working; the code lives in the :mod:`tmd.ebox` package (driver, emulator, image,
protocol, software E/BOX)."""

from .ebox.driver import EtherCATBackend, open_master  # noqa: F401
from .ebox.emulator import EmulatedMaster, EmulatedSdoError, _wait  # noqa: F401
from .ebox.image import *  # noqa: F401,F403
from .ebox.image import __all__ as _image_all
from .ebox.protocol import *  # noqa: F401,F403
from .ebox.protocol import __all__ as _protocol_all

__all__ = [*_image_all, *_protocol_all, "EmulatedMaster", "EmulatedSdoError", "EtherCATBackend",
           "open_master"]
