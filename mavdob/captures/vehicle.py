"""What flew: the vehicle type and frame, from the HEARTBEAT and the autopilot's parameters.

The analysis turns motor outputs 1-4 into the four rotor thrusts of a quadrotor.  On a fixed wing,
a submarine or a quadplane those outputs are control surfaces, throttle or thrusters, and reading
them as lift motors gives confident nonsense; so the type is looked at first, in this order:

1. the vehicle's own HEARTBEAT ``type`` (MAV_TYPE) and ``autopilot`` (what the autopilot says it is);
2. PX4's ``MAV_TYPE`` parameter (and ``SYS_AUTOSTART`` / ``CA_AIRFRAME`` for the airframe);
3. ArduPilot's parameters: ``Q_ENABLE``/``Q_FRAME_CLASS`` (an ArduPlane quadplane), ``FRAME_CLASS``
   and ``FRAME_TYPE`` (ArduCopter 3.5 on), the old ``FRAME`` (ArduCopter 3.4 and before).

Parameter meanings are ArduPilot's and PX4's parameter documentation (ardupilot.org "Complete
Parameter List", docs.px4.io "Parameter Reference" and "Airframes Reference").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Optional

# MAV_TYPE values (MAVLink common) of vehicles lifted by rotors only
MULTIROTOR_TYPES = {2: "quadrotor", 3: "coaxial", 13: "hexarotor", 14: "octorotor", 15: "tricopter",
                    29: "dodecarotor", 35: "decarotor", 43: "generic multirotor"}
QUADROTOR = 2
# ArduCopter FRAME_CLASS (3.5 and later)
COPTER_FRAME_CLASS = {0: "undefined", 1: "quad", 2: "hexa", 3: "octa", 4: "octaquad", 5: "y6", 6: "heli",
                      7: "tri", 8: "singlecopter", 9: "coax", 10: "bicopter", 11: "heli dual", 12: "dodecahexa",
                      13: "heli quad", 14: "deca", 15: "scripting matrix", 16: "6dof scripting", 17: "dynamic scripting"}
# ArduCopter FRAME_TYPE of FRAME_CLASS 1, and the old FRAME parameter (same numbers for 0-5 and 10)
COPTER_FRAME_TYPE = {0: "plus", 1: "x", 2: "v", 3: "h", 4: "v-tail", 5: "a-tail", 10: "y6b", 11: "y6f",
                     12: "betaflight x", 13: "dji x", 14: "clockwise x", 15: "i", 18: "betaflight x reversed", 19: "y4"}
# the layouts whose motor order the allocation knows (mavdob.captures.thrust)
KNOWN_LAYOUTS = {"plus": "plus", "x": "x"}
# PX4 SYS_AUTOSTART ranges of quadrotor airframes (Airframes Reference): X, +, and "quad wide" (X order)
PX4_QUAD_AUTOSTART = ((4000, 4999, "x"), (5000, 5999, "plus"), (10000, 10999, "x"))
# PX4 CA_AIRFRAME (control allocation, v1.13 on): 0 is a multirotor
PX4_CA_AIRFRAME = {0: "multirotor", 1: "fixed wing", 2: "standard vtol", 3: "tiltrotor vtol", 4: "tailsitter vtol",
                   5: "rover (ackermann)", 6: "rover (differential)", 7: "motors only", 8: "multirotor with tilt",
                   9: "custom", 10: "helicopter (tail esc)", 11: "helicopter (tail servo)", 12: "helicopter (coaxial)"}


@dataclass
class VehicleId:
    """What the capture says flew.

    multirotor: lifted by rotors only (None: nothing in the capture says).  layout: "x" or "plus"
    when the motor order is one the allocation knows.  reason: why the analysis cannot estimate
    (None: it can).  source: what the identification rests on.
    """

    system_id: Optional[int]
    mav_type: Optional[int]
    mav_type_name: str
    autopilot: Optional[int]
    autopilot_name: str
    multirotor: Optional[bool]
    frame: str
    layout: Optional[str]
    source: str
    reason: Optional[str] = None

    def to_json(self) -> dict:
        return asdict(self)


def _enum_name(enum: str, value: Optional[int], prefix: str) -> str:
    if value is None:
        return "unknown"
    from pymavlink.dialects.v20 import common

    entry = common.enums.get(enum, {}).get(int(value))
    return entry.name[len(prefix):].lower().replace("_", " ") if entry is not None else f"{enum} {value}"


def identify(system_id: Optional[int], mav_type: Optional[int], autopilot: Optional[int], params: dict[str, float],
             type_source: str = "HEARTBEAT", frame: str = "auto") -> VehicleId:
    """The vehicle from its MAV_TYPE (as ``type_source`` gave it), autopilot and parameters.

    frame: "auto", or "x"/"plus" to force the quadrotor layout (``--frame``); it never makes a
    vehicle that is not a quadrotor one.
    """
    sources = []
    if mav_type is not None:
        sources.append(f"{type_source} type {mav_type}")
    elif "MAV_TYPE" in params:
        mav_type = int(params["MAV_TYPE"])
        sources.append(f"parameter MAV_TYPE = {mav_type}")
    name = _enum_name("MAV_TYPE", mav_type, "MAV_TYPE_")
    ap_name = _enum_name("MAV_AUTOPILOT", autopilot, "MAV_AUTOPILOT_")
    multirotor: Optional[bool] = None if mav_type is None else mav_type in MULTIROTOR_TYPES
    frame_name, layout, reason = name, None, None

    if params.get("Q_ENABLE", 0) > 0 or ("Q_FRAME_CLASS" in params and "Q_ENABLE" not in params):
        qclass = int(params.get("Q_FRAME_CLASS", 0))
        frame_name = f"quadplane ({COPTER_FRAME_CLASS.get(qclass, f'class {qclass}')} lift, Q_FRAME_CLASS {qclass})"
        sources.append(f"Q_ENABLE = {params.get('Q_ENABLE', 1):g}, Q_FRAME_CLASS = {qclass}")
        multirotor = False
    elif multirotor is not False and "FRAME_CLASS" in params:
        fclass = int(params["FRAME_CLASS"])
        ftype = int(params.get("FRAME_TYPE", 1))
        sources.append(f"FRAME_CLASS = {fclass}" + (f", FRAME_TYPE = {ftype}" if "FRAME_TYPE" in params else ""))
        cls = COPTER_FRAME_CLASS.get(fclass, f"class {fclass}")
        if fclass == 1:
            frame_name = f"quad {COPTER_FRAME_TYPE.get(ftype, f'type {ftype}')}"
            layout = KNOWN_LAYOUTS.get(COPTER_FRAME_TYPE.get(ftype, ""))
            mav_type = QUADROTOR if mav_type is None else mav_type
        else:
            frame_name = cls
        multirotor = fclass not in (6, 8, 11, 13) if fclass else multirotor  # helicopters and singlecopters are not
    elif multirotor is not False and "FRAME" in params:
        ftype = int(params["FRAME"])
        frame_name = f"{MULTIROTOR_TYPES.get(mav_type, 'multirotor')} {COPTER_FRAME_TYPE.get(ftype, f'frame {ftype}')}"
        sources.append(f"FRAME = {ftype} (ArduCopter 3.4 and before)")
        if mav_type == QUADROTOR or mav_type is None:
            layout = KNOWN_LAYOUTS.get(COPTER_FRAME_TYPE.get(ftype, ""))
    elif mav_type == QUADROTOR:
        autostart = int(params.get("SYS_AUTOSTART", 0))
        hit = next((lay for lo, hi, lay in PX4_QUAD_AUTOSTART if lo <= autostart <= hi), None)
        if hit:
            frame_name, layout = f"quad {hit}", hit
            sources.append(f"SYS_AUTOSTART = {autostart}")
    if "CA_AIRFRAME" in params:
        ca = int(params["CA_AIRFRAME"])
        sources.append(f"CA_AIRFRAME = {ca} ({PX4_CA_AIRFRAME.get(ca, 'unknown')})")
        if ca != 0:
            multirotor = False
            frame_name = PX4_CA_AIRFRAME.get(ca, f"CA_AIRFRAME {ca}")

    if multirotor is None:
        # nothing says: the analysis the tool always did, said out loud
        frame_name, layout = "unknown (assumed quad x)", "x"
        sources.append("nothing in the capture names the vehicle type: a quadrotor assumed")
    elif multirotor and frame in ("x", "plus") and (mav_type in (None, QUADROTOR)):
        layout = frame
        sources.append(f"--frame {frame}")
    elif multirotor and layout is None and mav_type == QUADROTOR and not any("FRAME" in s for s in sources):
        layout = "x"
        frame_name = "quad (x assumed)"
        sources.append("no frame parameter: quad-X motor order assumed")

    if multirotor is False:
        reason = f"not a multirotor: a {frame_name if frame_name != name else name}; its outputs are not four lift motors"
    elif layout is None:
        reason = (f"a {frame_name}: the allocation of outputs 1-4 to thrust and torques here knows quadrotors "
                  "in + and X only")
    return VehicleId(system_id, mav_type, name, autopilot, ap_name, multirotor, frame_name, layout,
                     "; ".join(sources), reason)


def heartbeat_type(cap, system_id: Optional[int]) -> tuple[Optional[int], Optional[int]]:
    """(MAV_TYPE, MAV_AUTOPILOT) most often in the HEARTBEATs of ``system_id``'s flight controller
    (a component whose autopilot field is not MAV_AUTOPILOT_INVALID); (None, None) without one."""
    from collections import Counter

    beats = Counter((int(m.type), int(m.autopilot)) for m in cap.messages("HEARTBEAT")
                    if (system_id is None or m.get_srcSystem() == system_id) and m.autopilot != 8)
    if not beats:
        return None, None
    return beats.most_common(1)[0][0]
