"""The controller core: one Measurement in, one RotorCommand out.  Pure computation, no I/O.

It is the same object in the in-process studies (``experiment.py``) and behind the MAVLink link
(the controller process), so both fly the same code.  Its state is explicit: the observers'
filter states, the command filter, and the commands applied during the last period.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mavdob._jit import assign, borrowed, jit, preload, preloading
from mavdob.config import ObserverSpec, ReferenceSpec, Scenario
from mavdob.control.laws import AttitudeController, PositionController, attitude_law, command_filter_step, position_law
from mavdob.control.filters import filter_step_with, yaw_rate_prefilter
from mavdob.frames import rotation_zyx_of
from mavdob.control.mixer import Mixer, mix
from mavdob.control.observers import AccelerationDOB, VelocityDOB, filter_arrays
from mavdob.control.periodic import periodic_step
from mavdob.control.reference import AIRBORNE, LANDED, reference_arrays, reference_step
from mavdob.params import ControllerParams, VehicleParams
from mavdob.signals import Measurement, RotorCommand, interpolate


@dataclass
class CoreTelemetry:
    """What the core computed at its last update, for logs and figures (paper frames)."""

    f_hat_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tau_hat_rad_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler_d_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    u_demand: np.ndarray = field(default_factory=lambda: np.zeros(4))
    pos_d_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # the reference flown (NWU)
    saturated: bool = False


# core_step's small vectors at the head of its scratch (dob_in 6, mu 3, angles_d 2, vel_d 3, acc_d 3);
# then the prefiltered body rates (3), then the filters' (y, x[k+1]).
WORK_VECTORS = 17


class ControllerCore:
    """Observers + hierarchical controller + mixer for one vehicle and one observer kind."""

    def __init__(
        self,
        nominal: VehicleParams,
        controller: ControllerParams,
        observers: ObserverSpec,
        observer: str,
        dt_s: float,
        setpoint_m=(0.0, 0.0, 1.0),
        reference: ReferenceSpec | None = None,
    ):
        self.nominal = nominal
        self.observer = observer
        self.dt_s = dt_s
        self._setpoint_m = np.array(setpoint_m, dtype=float)
        # The reference's constants and state (control/reference.py): a held set point by default.
        self.reference_c, self.reference_state = reference_arrays(reference or ReferenceSpec(speed_m_s=0.0), dt_s)
        self.g = nominal.gravity_m_s2
        self.inertia = np.array(nominal.inertia_kg_m2)
        self.abdob = AccelerationDOB(observer, observers, dt_s)
        self.vbdob = VelocityDOB(observer, observers, dt_s)
        self.position = PositionController(controller, nominal.mass_kg, self.g)
        self.attitude = AttitudeController(controller, nominal.inertia_kg_m2, dt_s)
        self.mixer = Mixer(nominal)
        self.rate_filter = yaw_rate_prefilter(controller.yaw_rate_cutoff_hz, dt_s)  # (M, x): filters.filter_step
        # The commands applied during the last period; update() rewrites them in place.
        self.mu_applied = np.zeros(3)
        self.ang_acc_applied = np.zeros(3)
        self.telemetry = CoreTelemetry()
        # What core_step needs besides the measurement: constants, and state arrays that it
        # advances in place (so these references stay valid).
        cf = self.attitude.command_filter
        abdob_f, vbdob_f = filter_arrays(self.abdob, 3), filter_arrays(self.vbdob, 6)
        self._kernel_args = (
            self.g, self.inertia, self._setpoint_m, self.reference_c, self.reference_state,
            self.position.constants, self.attitude.constants,
            *abdob_f, *vbdob_f, cf.coeffs, cf.state, *self.rate_filter,
            self.mixer.A, self.mixer.A_inv, self.mixer.w2_min, self.mixer.w2_max,
            self.mu_applied, self.ang_acc_applied,
            # core_step's scratch, made once (an array allocated every sample costs about 20 ns):
            # its small vectors, the prefiltered rates (3), then the largest filter's (y (3), x[k+1])
            np.zeros(WORK_VECTORS + 3 + 3 + max(abdob_f[1].size, vbdob_f[1].size, self.rate_filter[1].size)),
            np.zeros((3, 2)),  # the command-filtered desired angles and their derivatives
        )
        self._step = False  # core_step's entry point for this tuple's types, found at the first update
        # Loaded now, not at the first sample (see _jit.preload); on copies, so the state stays
        # (made only when it loads: the compiled loop builds 8 cores a sweep sample, and never preloads).
        if preloading(core_step):
            scratch = [a.copy(order="K") if isinstance(a, np.ndarray) else a for a in self._kernel_args]
            hover = (np.array([0.0, 0.0, self.g]), np.zeros(3), np.zeros(3), self._setpoint_m.copy(), np.zeros(3))
            preload(core_step, *hover, tuple(scratch), True, *(np.empty(n) for n in (3, 3, 3, 4, 4, 4, 3)))

    @property
    def setpoint_m(self) -> np.ndarray:
        """The set point (NWU, m): the first target of the reference."""
        return self._setpoint_m

    @setpoint_m.setter
    def setpoint_m(self, value) -> None:
        # In place: the compiled core_step holds this array (in _kernel_args), not the attribute.
        self._setpoint_m[:] = np.asarray(value, dtype=float)

    def land_now(self, speed_m_s: float = 0.5, ground_height_m: float | None = None) -> None:
        """Start the landing segment of control/reference.py from where the reference is now: down
        at ``speed_m_s`` (m/s) to the ground, taken at ``ground_height_m`` (NWU z, m) or else at the
        height of the first sample (a take-off from the ground).  For the node's --land-after."""
        rc, rs = self.reference_c, self.reference_state
        if not rs[0]:
            raise RuntimeError("land_now before the first sample: the reference has not started")
        if not rc[0] > 0.0:  # a held set point: start the path where the reference is
            rc[0] = speed_m_s
            rs[3:6] = rs[11:14] = rs[17:20]
            rs[6:9] = rs[14:17] = 0.0
        rc[0] = min(rc[0], speed_m_s)
        rc[14] = 1.0
        if ground_height_m is not None:
            rs[10] = ground_height_m
        rs[1] = rc[4] + 1.0  # the landing target (reference_step), past the last waypoint
        rs[2] = 0.0

    @property
    def landed(self) -> bool:
        """True once a landing has touched down (control/reference.py)."""
        return bool(self.reference_state[9] == LANDED)

    @property
    def airborne(self) -> bool:
        """False while a take-off waits on the ground with the observers held (control/reference.py)."""
        if self.reference_state[0]:
            return bool(self.reference_state[9] == AIRBORNE)
        return not self.reference_c[5] > 0.0

    def ride_through(self, previous: Measurement, m: Measurement, lost: int) -> None:
        """Run the core through ``lost`` samples that never arrived between ``previous`` and ``m``.

        The filters are discretised for one period: a sample that comes n periods after the last
        would be read as one period's change.  So each lost sample is rebuilt by linear
        interpolation and flown as if it had arrived, its command discarded.  Call it before
        ``update(m)``.

        The discarded commands are taken as applied, although the vehicle held the last one
        answered.  Feeding the observers the command really held makes them charge the whole gap
        to the disturbance, and the next answer over-corrects: on the paper scenario at 500 Hz with
        10 % random loss that diverged, while this rule keeps the position RMS within 1.6x the
        loss-free figure (tests/test_core.py).
        """
        for j in range(1, lost + 1):
            self.update(interpolate(previous, m, j / (lost + 1)))

    @classmethod
    def from_scenario(cls, scenario: Scenario, observer: str, dt_s: float | None = None) -> "ControllerCore":
        """The core a scenario describes; ``dt_s`` overrides the scenario's control period (the link's rate)."""
        return cls(
            scenario.nominal_vehicle(),
            scenario.controller,
            scenario.observers,
            observer,
            scenario.dt_s if dt_s is None else dt_s,
            scenario.reference.setpoint_m,
            scenario.reference,
        )

    def update(self, m: Measurement) -> RotorCommand:
        """One control period: observers, position loop, attitude loop, mixer (``core_step``).

        The compiled core_step is called through its one compiled overload's entry point when the
        five vectors are what that overload takes (float64, one dimension, contiguous: what the
        sensors and the link produce), skipping numba's typing of every argument on each call
        (the ``_kernel_args`` tuple alone has 27 entries); anything else goes through the
        dispatcher, as np.asarray of it.  The same compiled code runs either way."""
        cf = self.attitude.command_filter
        f_hat, tau_hat, euler_d = np.empty(3), np.empty(3), np.empty(3)
        u_demand, omega, u_achieved, pos_d = np.empty(4), np.empty(4), np.empty(4), np.empty(3)
        f, w, e, p, v = m.specific_force_body_m_s2, m.omega_body_rad_s, m.euler_rad, m.pos_world_m, m.vel_world_m_s
        step = self._step
        if step is False:
            step = self._step = _core_step_entry(self._kernel_args)
        if step is None or not (_is_vector(f) and _is_vector(w) and _is_vector(e) and _is_vector(p) and _is_vector(v)):
            step, f64 = core_step, np.asarray
            f, w, e = f64(f, dtype=float), f64(w, dtype=float), f64(e, dtype=float)
            p, v = f64(p, dtype=float), f64(v, dtype=float)
        saturated = step(f, w, e, p, v, self._kernel_args, not cf.initialised,
                         f_hat, tau_hat, euler_d, u_demand, omega, u_achieved, pos_d)
        cf.initialised = True
        self.abdob.estimate_m_s2, self.vbdob.estimate_rad_s2 = f_hat, tau_hat
        t = self.telemetry
        t.f_hat_m_s2, t.tau_hat_rad_s2, t.euler_d_rad = f_hat, tau_hat, euler_d
        t.u_demand, t.saturated = u_demand, saturated
        t.pos_d_m = pos_d
        return RotorCommand(omega_rad_s=omega, u_achieved=u_achieved, saturated=saturated)


_F8 = np.dtype(np.float64)
_UNIT_STRIDE = (8,)  # one dimension, contiguous float64


def _is_vector(x) -> bool:
    """Whether ``x`` is what core_step's compiled overload takes for a measurement vector: a float64
    ndarray of one dimension, contiguous (its strides say both at once).  Its entry point does not
    check: a strided or integer array would be read as if it were this."""
    return type(x) is np.ndarray and x.dtype is _F8 and x.strides == _UNIT_STRIDE


def _core_step_entry(kernel_args: tuple):
    """The entry point of the compiled overload of core_step that takes this core's ``kernel_args``
    as numba types them, and float64 vectors of one dimension (any layout reads a contiguous one
    correctly); None without numba or without such an overload (the dispatcher then chooses).
    Checked once per core (ControllerCore.update keeps it): the entry point itself checks nothing,
    so a core whose tuple had other types would be read wrongly by another overload's."""
    overloads = getattr(core_step, "overloads", None)
    if not overloads:
        return None
    from numba import typeof

    args_type = typeof(kernel_args)
    for signature, cres in overloads.items():
        vectors = all(str(getattr(a, "dtype", "")) == "float64" and getattr(a, "ndim", 0) == 1 for a in signature[:5])
        if vectors and signature[5] == args_type:
            return cres.entry_point
    return None


@jit
def core_step(
    f_body, omega_body, euler, pos, vel,  # the measurement
    core, cf_initialise,  # the core: ControllerCore._kernel_args (see __init__)
    f_hat, tau_hat, euler_d, u_demand, omega_cmd, u_achieved, pos_d,  # written (pos_d: the reference flown)
) -> bool:
    """ControllerCore.update in compiled code: the same observers, laws and mixer that the classes
    call, in one call from Python.  Advances the filters' states and the applied commands in place;
    returns True when the mixer cut the demand.  Writes the reference flown at this sample (p_d of
    eq. (28), NWU, m: control/reference.py) to pos_d.

    ``core`` is ``ControllerCore._kernel_args``, one tuple unpacked here: the compiled loop
    (studies/batch.py) then passes it on whatever it holds, and numba can inline this kernel there
    (it cannot inline a call with ``*args``; see _jit.jit).  A new constant or state goes into
    ``_kernel_args`` and into the unpacking below, at the same place."""
    # Unpacked through borrowed aliases (_jit.borrowed): about 20 arrays, whose references numba would
    # otherwise count at each call and at each view below.  Safe: they are the core's state and
    # constants, which outlive the call (ControllerCore holds them; fly passes them borrowed already).
    (g, inertia, setpoint, ref_c, ref_s, position_c, attitude_c, abdob_M, abdob_x, abdob_lines, abdob_ring,
     vbdob_M, vbdob_x, vbdob_lines, vbdob_ring, cf_coeffs, cf_state, rate_M, rate_x,
     mix_A, mix_A_inv, w2_min, w2_max, mu_applied, ang_acc_applied, work, desired) = borrowed(core)
    # The small vectors below share the core's scratch (``work``: no allocation a sample).
    dob_in, mu, angles_d, vel_d, acc_d = work[0:6], work[6:9], work[9:11], work[11:14], work[14:17]
    z = work[WORK_VECTORS + 3:]  # the filters' (y, x[k+1])
    if rate_x.size > 0:  # the yaw-rate prefilter (ControllerParams.yaw_rate_cutoff_hz): what the VbDOB and eq. (42)-(45) see
        w_body = work[WORK_VECTORS:WORK_VECTORS + 3]
        filter_step_with(rate_M, rate_x, omega_body, w_body, z)
        omega_body = w_body
    for i in range(WORK_VECTORS):
        work[i] = 0.0
    r = rotation_zyx_of(euler[0], euler[1], euler[2])  # R[i, j] = r[3 i + j]
    by_attitude = position_c[12] > 0.0  # ControllerParams.abdob_input == "attitude"
    for i in range(3):
        a = 0.0  # (R v)_i summed as matvec sums it (the same rounding)
        if by_attitude:  # specific force less the applied thrust per mass (0, 0, U1/m), into the world
            for j in range(3):
                a += r[3 * i + j] * (f_body[j] - mu_applied[j])
            dob_in[i] = a
        else:  # measured world acceleration a = R f + (0, 0, -g), less the applied mu
            for j in range(3):
                a += r[3 * i + j] * f_body[j]
            dob_in[i] = (a - g if i == 2 else a) - mu_applied[i]
    phase = reference_step(pos, vel, setpoint, ref_c, ref_s, pos_d, vel_d, acc_d)
    if phase == AIRBORNE:  # the observers run
        filter_step_with(abdob_M, abdob_x, dob_in[0:3], f_hat, z)  # AbDOB, eq. (26)
        periodic_step(abdob_lines, abdob_ring, f_hat, True)  # its delay lines, if any (control/periodic.py)
        for i in range(3):
            dob_in[i], dob_in[3 + i] = omega_body[i], ang_acc_applied[i]
        filter_step_with(vbdob_M, vbdob_x, dob_in, tau_hat, z)  # VbDOB, eq. (33)
        periodic_step(vbdob_lines, vbdob_ring, tau_hat, False)
    else:  # on the ground before take-off or after landing: held, no integration of its reaction
        for i in range(3):
            f_hat[i], tau_hat[i] = 0.0, 0.0

    u1, phi_d, theta_d = position_law(pos, vel, pos_d, vel_d, acc_d, f_hat, position_c, mu)
    angles_d[0], angles_d[1] = phi_d, theta_d
    command_filter_step(angles_d, euler[0:2], cf_coeffs, cf_state, cf_initialise, desired)
    u_demand[0] = u1
    attitude_law(euler, omega_body, desired, tau_hat, attitude_c, euler_d, u_demand[1:])
    if phase == LANDED:  # on the ground: rotors to idle
        for i in range(4):
            u_demand[i] = 0.0
    saturated = mix(u_demand, mix_A, mix_A_inv, w2_min, w2_max, omega_cmd, u_achieved)

    # What was really applied, for the observers' next sample: the thrust the mixer granted
    # scales the thrust vector of mu (after the bounds: position_law), or, by attitude, acts along
    # the body axis the vehicle has then; the torques it granted divided by the nominal inertia.
    if by_attitude:
        mu_applied[0], mu_applied[1], mu_applied[2] = 0.0, 0.0, u_achieved[0] / position_c[6]
    else:
        thrust_ratio = u_achieved[0] / u1
        assign(mu_applied, mu)
        mu_applied[2] += g
        mu_applied *= thrust_ratio
        mu_applied[2] -= g
    for i in range(3):
        ang_acc_applied[i] = u_achieved[1 + i] / inertia[i]
    return saturated
