"""What the emulated PLC refuses before a request touches its register image (transport-free).

The Modbus server's access hook (plc_interface/emulated_plc.py) asks `refusal()` for every
request. Kept apart from the server so the range check a real machine relies on is one small
function that the mutation tests (docs/mutation.md) and the unit tests reach without a socket.

- Coils and discrete inputs are not in the map: exception 2 (illegal data address), as
  docs/registers.md says of every undefined address. So is FC4 when the feedback lives in
  holding registers (`feedback_table = "holding"`: the input table is a placeholder).
- Every function code that writes holding registers (6, 16, 22 mask write with the masked
  result, 23 read/write) passes the same range check: a value above the setpoint register's
  limit (plc.setpoint_max_mA in µA, or the full scale in counts) on the hoist or crowd setpoint
  register is refused with exception 3 (illegal data value), and nothing of the request is
  stored. The control word and heartbeat take any 16-bit value.

Who may write (exception 6, one controlling client) depends on the connections and stays in
the server.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from plc_interface.regmap import RegisterCodec

log = logging.getLogger(__name__)

FC_READ_HOLDING = 3
FC_READ_INPUT = 4
# Every function code that writes holding registers: each one passes the same range check.
WRITE_FCS = (6, 16, 22, 23)
BIT_FCS = (1, 2, 5, 15)  # coils and discrete inputs: the map defines none

ILLEGAL_ADDRESS = 2
ILLEGAL_VALUE = 3


def feedback_fc(codec: RegisterCodec) -> int:
    """The function code that reads the feedback: FC3 with feedback_table = "holding", else FC4."""
    return FC_READ_HOLDING if codec.registers.feedback_table == "holding" else FC_READ_INPUT


def refusal(codec: RegisterCodec, function_code: int, address: int, set_values: Sequence[int] | None) -> int | None:
    """The Modbus exception code that refuses this request (2 or 3), or None to serve it.

    address: the first register the request writes (or reads); set_values: the values it would
    store there, in order (empty or None for a read)."""
    if function_code in BIT_FCS or (function_code == FC_READ_INPUT and feedback_fc(codec) != FC_READ_INPUT):
        return ILLEGAL_ADDRESS
    if function_code not in WRITE_FCS:
        return None
    r = codec.registers
    limit = codec.setpoint_register_max()
    for i, value in enumerate(set_values or ()):
        if address + i in (r.hoist_setpoint_uA, r.crowd_setpoint_uA) and int(value) > limit:
            log.warning("refused setpoint write %d at register %d (FC%d, max %d)", value, address + i,
                        function_code, limit)
            return ILLEGAL_VALUE
    return None
