"""ArduCopter-compatible flight-controller stub for the simulated MorphoGear hexacopter.

Three layers, each usable on its own:

* firmware logic, cut as ArduCopter's source is (:mod:`.firmware` the loop and mode switching,
  :mod:`.mode` and one ``mode_*`` module per flight mode, :mod:`.land_detector`, :mod:`.failsafes`,
  :mod:`.arming`, :mod:`.gcs_mavlink` and :mod:`.commands` for incoming MAVLink,
  :mod:`.params_protocol`, :mod:`.telemetry`, :mod:`.extnav`; with :mod:`.mission`,
  :mod:`.params_store`, :mod:`.battery`, :mod:`.sensors`): plain classes stepped with a time
  argument;
* controllers (:mod:`.control`): pure cascaded position -> velocity -> attitude -> rate control
  and the hexarotor mixer (estimate + setpoint in, motor demands out);
* I/O (:mod:`.server`, :mod:`.runner`): pymavlink framing over TCP/UDP sockets in one selector
  thread, and the real-time / lockstep runners that step physics, FC and telemetry at declared
  rates.

``FlightController(vehicle, params)`` is the in-process API: ``step(dt_s)``, ``handle(msg)``
returns the direct replies, ``outgoing()`` drains telemetry and asynchronous messages.
"""

from mav_sim_stub.fc.firmware import FlightController, Mode
from mav_sim_stub.fc.params_store import FcParams

__all__ = ["FlightController", "FcParams", "Mode"]
