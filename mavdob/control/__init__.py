"""The controller core: pure computation, no I/O.

Owns the Q filters (eq. 18-19), the disturbance observers (eq. 20, 26, 33), the control laws
(eq. 22-32, 42-45) and their command filter, the mixer (inverse of eq. 10), ``ControllerCore``
(Measurement -> RotorCommand) and the supervisor (the normal / hold / failsafe / recover mode
machine, dead reckoning and the failsafe law).

May import: numpy, scipy, and the shared vocabulary (``mavdob.params``, ``config``, ``frames``,
``signals``, ``airframe``, ``_jit``).  Never pymavlink, sockets, ``sim_bridge``, ``mavdob.link``,
``captures``, ``studies`` or ``commands``.
"""
