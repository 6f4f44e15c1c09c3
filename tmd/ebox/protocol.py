"""EtherCAT as the E/BOX speaks it: states, AL status codes, the PDO objects and
their sizes, the errors of the bus.

The values follow SOEM (``ethercattype.h``: ``ec_state``, ``EC_NOFRAME``) and the
E/BOX's layouts in SOEM's ``test/linux/ebox/ebox.c``.
"""

from __future__ import annotations

from ..errors import TmdError

__all__ = ["INIT", "PREOP", "SAFEOP", "OP", "STATE_ERROR", "STATE_ACK", "STATE_NAMES",
           "NOFRAME", "SM2_ASSIGN", "SM3_ASSIGN", "RX_PDO", "TX_PDO", "PDO_BYTES", "WATCHDOG",
           "AL_SM_WATCHDOG", "AL_STATUS_TEXT", "SLAVE_NAME", "PRODUCT_CODES", "EtherCATError",
           "state_text"]

#: The name the E/BOX gives in its SII EEPROM, which the driver expects of its slave.
SLAVE_NAME = "E/BOX"
#: The E/BOX's product codes (its SII's, SOEM's eep_id, pysoem's slave.id), as the
#: public TU/e master (ec.h, EBOX_DEV_ID and EBOX_DEV_ID2) knows the box by them; the
#: box is found by one of these or by its name.
PRODUCT_CODES = (0x01107001, 0x00904004)

# EtherCAT states (SOEM ec_state); ACK shares the ERROR bit
INIT, PREOP, SAFEOP, OP = 0x01, 0x02, 0x04, 0x08
STATE_ERROR = STATE_ACK = 0x10
STATE_NAMES = {INIT: "INIT", PREOP: "PRE-OP", SAFEOP: "SAFE-OP", OP: "OP"}

#: SOEM's EC_NOFRAME: what receive_processdata returns when no frame came back.
NOFRAME = -1

# PDO assignment: sync manager 2 (outputs) and 3 (inputs), and the PDOs they hold
SM2_ASSIGN, SM3_ASSIGN = 0x1C12, 0x1C13
RX_PDO, TX_PDO = 0x1600, 0x1A00
#: Bytes of the E/BOX's PDOs: the standard mapping and the stream mapping of ebox.c.
PDO_BYTES = {0x1600: 10, 0x1601: 1, 0x1A00: 23, 0x1A01: 201}

WATCHDOG = 0.1  # [s] the box's sync-manager watchdog
AL_SM_WATCHDOG = 0x001B  # AL status code: sync manager watchdog
AL_STATUS_TEXT = {AL_SM_WATCHDOG: "sync manager watchdog",
                  0x001D: "invalid output configuration", 0x001E: "invalid input configuration"}



class EtherCATError(TmdError, RuntimeError):
    """The bus or the slave failed: lost frames, a wrong working counter, a slave
    that left OP or did not reach a state, a wrong PDO mapping. The message says
    what and when."""




def state_text(state: int, al_status: int = 0) -> str:
    """An EtherCAT state as text: ``SAFE-OP+ERROR (AL status 0x001B: sync manager
    watchdog)``."""
    name = STATE_NAMES.get(state & 0x0F, f"state {state & 0x0F:#x}")
    if not state & STATE_ERROR:
        return name
    what = AL_STATUS_TEXT.get(al_status)
    return f"{name}+ERROR (AL status 0x{al_status:04X}{': ' + what if what else ''})"

