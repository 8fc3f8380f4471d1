"""Studies: in-process experiments and Table II, two-process flights, the robustness table, fuzzing
of both processes' receiving code, figures.

These drive both sides (the controller core and the simulator) and so sit above both.  May
import everything below (shared vocabulary, ``control``, ``link``, ``captures``, ``sim_bridge``);
never ``commands``.
"""
