"""The simulator process's record of a run (``mavdob-sim --record``): one row per step.

Kept apart from the bridge, which runs the link: these rows are what ``mavdob fly`` joins, on
``t_usec``, with the controller's record (``mavdob.link.node_record``) to compute Table II.
"""

from __future__ import annotations

import numpy as np

KEYS = ("t_usec", "pos_nwu", "vel_nwu", "euler_nwu", "omega_rotor", "omega_applied", "cmd_t_usec", "armed", "idle")


class FlightRecord:
    """Per-step lists, appended to as the run goes (``add_state`` at each sample, ``add_command``
    once it is applied), turned into arrays once at the end."""

    def __init__(self):
        self.rows: dict[str, list] = {k: [] for k in KEYS}

    def add_state(self, t_usec: int, state: np.ndarray) -> None:
        """The true state at sample time ``t_usec`` (paper frames: NWU position m, velocity m/s,
        Euler angles rad at state[0:9]; rotor speeds rad/s at state[12:16])."""
        r = self.rows
        r["t_usec"].append(t_usec)
        r["pos_nwu"].append(state[0:3].copy())
        r["vel_nwu"].append(state[3:6].copy())
        r["euler_nwu"].append(state[6:9].copy())
        r["omega_rotor"].append(state[12:16].copy())

    def add_command(self, cmd_t_usec: int, armed: bool, idle: bool, omega_applied) -> None:
        """The command applied over the step of the last ``add_state``: which sample it answered
        (-1: the initial hover command), whether it was armed, whether the rotors idled instead,
        and the rotor speeds held (rad/s, after the model's clamp; an array the caller no longer
        writes to: kept as it is, not copied)."""
        r = self.rows
        r["cmd_t_usec"].append(cmd_t_usec)
        r["armed"].append(armed)
        r["idle"].append(idle)
        r["omega_applied"].append(omega_applied)

    def trim(self) -> None:
        """Keep whole rows only (a run stopped between recording and stepping leaves a partial one)."""
        n = min(len(v) for v in self.rows.values()) if self.rows["t_usec"] else 0
        for key in self.rows:
            del self.rows[key][n:]

    def arrays(self, dt_us: int, seed: int, setpoint_nwu_m) -> dict[str, np.ndarray]:
        """Per step k: t_usec (int64) of the sample, the true state at it (pos_nwu m, vel_nwu m/s,
        euler_nwu rad, omega_rotor rad/s: paper frames), the rotor command applied over the step
        (omega_applied rad/s, after the model's clamp), which sample that command answered
        (cmd_t_usec, -1 = the initial hover command), whether it was armed, and whether the rotors
        idled instead (idle: no answer newer than hold_time_s)."""
        r = self.rows
        n = len(r["t_usec"])
        return {
            "t_usec": np.array(r["t_usec"], dtype=np.int64),
            "pos_nwu": np.array(r["pos_nwu"], dtype=float).reshape(n, 3),
            "vel_nwu": np.array(r["vel_nwu"], dtype=float).reshape(n, 3),
            "euler_nwu": np.array(r["euler_nwu"], dtype=float).reshape(n, 3),
            "omega_rotor": np.array(r["omega_rotor"], dtype=float).reshape(n, 4),
            "omega_applied": np.array(r["omega_applied"], dtype=float).reshape(n, 4),
            "cmd_t_usec": np.array(r["cmd_t_usec"], dtype=np.int64),
            "armed": np.array(r["armed"], dtype=bool),
            "idle": np.array(r["idle"], dtype=bool),
            "dt_us": np.array(dt_us, dtype=np.int64),
            "seed": np.array(seed, dtype=np.int64),
            "setpoint_nwu": np.array(setpoint_nwu_m, dtype=float),
        }
