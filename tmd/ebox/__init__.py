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

The loop:

- :class:`EBox` -- the fixed-rate loop around a backend (the virtual rig, or the E/BOX);
- :class:`Run` -- what one run recorded, sample by sample, and how it ended;
- :class:`LinearController` -- a linear controller from y = [theta1, theta2, u_shunt,
  force] to u = [dac1, dac2], its gains settable while it runs;
- :func:`pd_controller` -- the payload PD (K1, D1) and the TMD PD (Kp2, D2);
- :func:`leadlag_controller` -- the payload's lead-lag filter in place of its PD, and the
  TMD PD;
- :func:`white_noise` -- seeded zero-mean Gaussian noise [V], optionally band-limited
  and clipped;
- :data:`INPUTS` -- the input channels' names and units, in the order of a measurement y;
- :data:`OUTPUTS` -- the output channels' names and units, in the order of a run's dac
  columns;
- :data:`MAX_SATURATION` -- the default share of a run's samples at the current limit
  beyond which the run is invalid;
- :data:`RAMP_SECONDS` -- how long a stop takes the outputs to 0 V [s];
- :func:`wait_until` -- sleep to just before a deadline, then spin;
- :exc:`EndRun` -- raised by a controller to end a run normally before its planned
  length;
- :exc:`RigLimitError` -- an experiment asks for more than the rig can do (checked
  before it runs).

Stopping:

- :data:`STOP` -- the process's stop request, which every loop obeys;
- :class:`StopRequest` -- a request to stop, with its reason;
- :func:`stop_on_signals` -- while inside, SIGINT, SIGTERM and SIGHUP set a stop request
  instead of ending the process;
- :func:`exit_status` -- the exit status of a command that ran a loop.

The process image:

- :data:`RX_FORMAT` -- the struct format of the outputs to the box (RxPDO): 10 bytes;
- :data:`TX_FORMAT` -- the struct format of the inputs from the box (TxPDO): 23 bytes;
- :func:`pack_outputs` -- the RxPDO for the two DAC voltages;
- :func:`unpack_inputs` -- the TxPDO, as :class:`Inputs`;
- :class:`Inputs` -- the TxPDO's fields: status, counter, digital inputs, the two ADCs'
  counts, ``tsain`` and the two encoders' counts;
- :func:`dac_counts` -- DAC volts to counts, clipped to +-32767 (never wrapped);
- :func:`adc_volts` -- ADC counts to volts: +-100000 counts is +-10 V;
- :class:`EncoderUnwrapper` -- int32 encoder counts to a continuous count, across the
  32-bit wrap.

EtherCAT:

- :class:`EtherCATBackend` -- the E-box backend over an EtherCAT master (pysoem's, or the
  emulator);
- :func:`open_master` -- a pysoem master on a network interface (root or CAP_NET_RAW);
- :class:`EmulatedMaster` -- a master with pysoem's semantics and one emulated E/BOX on
  the bus, backed by the virtual rig;
- :exc:`EtherCATError` -- the bus or the slave failed;
- :data:`SLAVE_NAME` -- the name the E/BOX gives in its SII EEPROM, which the driver
  expects;
- :data:`NOFRAME` -- SOEM's EC_NOFRAME: no frame came back.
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
