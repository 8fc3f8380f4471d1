"""mavdob: a quadrotor companion controller with the disturbance observers of Zaki & Unel.

The controller core (``filters``, ``observers``, ``controller``, ``mixer``, ``core``) is pure
computation: no I/O, no simulator, no MAVLink.  Shared vocabulary that the simulator may use too
lives in ``params``, ``config`` and ``frames``.  Modules that drive both (``experiment``, ``cli``)
sit on top.
"""

__version__ = "0.1.0"
