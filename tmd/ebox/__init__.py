"""The E-box: the loop that runs a controller on a rig, and the E/BOX over EtherCAT.

Each module has one job:

- :mod:`~tmd.ebox.protocol` -- EtherCAT states, AL status codes, the PDO objects,
  :class:`EtherCATError`, ``state_text``;
- :mod:`~tmd.ebox.image` -- the process image: layouts, sizes, volts <-> counts,
  pack/unpack, the encoder unwrapper;
- :mod:`~tmd.ebox.controllers` -- :class:`LinearController`, :func:`pd_controller`,
  :func:`leadlag_controller`;
- :mod:`~tmd.ebox.loop` -- :class:`EBox` (the fixed-rate loop), :class:`Run`, timing;
- :mod:`~tmd.ebox.stop` -- stop requests: Ctrl-C and SIGTERM become one request
  every running loop obeys (ramp to 0 V, run kept and marked aborted);
- :mod:`~tmd.ebox.driver` -- :class:`EtherCATBackend` over a pysoem-shaped master,
  its keep-alive, :func:`open_master`;
- :mod:`~tmd.ebox.emulator` -- :class:`EmulatedMaster`, the in-process E/BOX of
  bytes with pysoem's semantics, for fast tests;
- :mod:`~tmd.ebox.slave`, :mod:`~tmd.ebox.softbox` -- the software E/BOX: an
  EtherCAT slave (ESC registers, SII EEPROM, AL state machine, CoE mailbox) on a
  raw socket that real SOEM drives unchanged, with the virtual rig behind it.

pysoem is imported only when a real master is opened.
"""

from .controllers import LinearController, leadlag_controller, pd_controller
from .driver import EtherCATBackend, open_master
from .emulator import EmulatedMaster, EmulatedSdoError
from .image import (ADC_FULL_SCALE, DAC_FULL_SCALE, RX_FORMAT, TX_FORMAT, EncoderUnwrapper,
                    Inputs, adc_volts, dac_counts, pack_inputs, pack_outputs, unpack_inputs,
                    unpack_outputs)
from .errors import EndRun, RigLimitError
from .loop import INPUTS, MAX_SATURATION, OUTPUTS, RAMP_SECONDS, EBox, Run, wait_until, white_noise
from .stop import STOP, StopRequest, exit_status, stop_on_signals
from .protocol import (AL_SM_WATCHDOG, AL_STATUS_TEXT, INIT, NOFRAME, OP, PDO_BYTES, PREOP,
                       RX_PDO, SAFEOP, SLAVE_NAME, SM2_ASSIGN, SM3_ASSIGN, STATE_ACK, STATE_ERROR,
                       STATE_NAMES, TX_PDO, WATCHDOG, EtherCATError, state_text)

__all__ = [
    # the loop (what tmd.ebox exported as a module)
    "EndRun", "RigLimitError", "LinearController", "pd_controller", "leadlag_controller", "Run",
    "EBox", "white_noise", "MAX_SATURATION", "INPUTS", "OUTPUTS", "RAMP_SECONDS", "wait_until",
    "STOP", "StopRequest", "stop_on_signals", "exit_status",
    # the E/BOX over EtherCAT (what tmd.ethercat exported)
    "RX_FORMAT", "TX_FORMAT", "Inputs", "pack_outputs", "unpack_inputs", "dac_counts",
    "adc_volts", "EncoderUnwrapper", "EtherCATError", "EmulatedMaster", "EtherCATBackend",
    "open_master", "SLAVE_NAME", "NOFRAME",
]
