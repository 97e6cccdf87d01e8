"""The servo bus: a Dynamixel driver on dynamixel-sdk (P1 and P2), its control tables and faults.

``DynamixelBus`` (in :mod:`companion.servo.driver`) implements ``companion.servo.interfaces.ServoBus``
for the params' servo map; :mod:`companion.servo.faults` holds the typed faults;
:mod:`foundation.control_table` the MX control tables; :mod:`companion.servo.tools` the
scan / set-id / set-baud bench tools.
"""

from companion.servo.driver import BusRates, DynamixelBus
from companion.servo.faults import (
    ServoCorruptReply,
    ServoFault,
    ServoHardwareError,
    ServoLimitError,
    ServoMissing,
    ServoModelMismatch,
    ServoPortError,
    ServoRejected,
    ServoTimeout,
)

__all__ = ["BusRates", "DynamixelBus", "ServoCorruptReply", "ServoFault", "ServoHardwareError",
           "ServoLimitError", "ServoMissing", "ServoModelMismatch", "ServoPortError", "ServoRejected",
           "ServoTimeout"]
