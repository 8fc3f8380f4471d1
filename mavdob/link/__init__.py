"""MAVLink on the wire, and the controller process around the core.

Owns the codec (Measurement <-> HIL_SENSOR, ATTITUDE, ...; HIL_ACTUATOR_CONTROLS), the pymavlink
connections of both processes, the inbound guard, signing, the fault-injecting proxy, and ``ControllerNode``, which only moves messages between a connection and
``mavdob.control``.

May import: pymavlink, sockets, the shared vocabulary and ``mavdob.control``.  The simulator
process (``sim_bridge.bridge``) uses this package too.  Never ``studies`` or ``commands``.
"""
