"""mavdob: a quadrotor companion controller with the disturbance observers of Zaki & Unel.

The parts, from the bottom up (each subpackage's docstring says what it owns and may import):

- shared vocabulary, importable by the controller and the simulator alike: ``params`` (Table I
  and every constant the paper leaves out), ``config`` (scenarios from TOML), ``frames`` (the one
  NWU/FLU <-> NED/FRD boundary), ``signals`` (Measurement, RotorCommand), ``airframe`` (rotor
  geometry, eq. 10) and ``_jit`` (the compiler decorator of the per-step kernels);
- ``control``: the controller core, pure computation (filters, observers, control laws, mixer,
  core, and the supervisor's mode machine, dead reckoning and failsafe law);
- ``link``: MAVLink on the wire (codec, connections, inbound guard, signing, fault proxy) and
  the controller process's node, which only moves messages;
- ``captures``: tlogs written and read, replay of our own captures, analysis of an autopilot's;
- ``studies``: in-process experiments, Table II, two-process flights, the robustness table,
  fuzzing of both processes' receiving code, figures;
- ``commands``: the console commands, on top of everything.

``sim_bridge`` (the simulator) imports the shared vocabulary and the link, never ``control``'s
state or the commands; ``control`` imports neither pymavlink, sockets nor the simulator
(``tests/test_layering.py``).
"""

__version__ = "0.1.0"
