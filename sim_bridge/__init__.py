"""sim_bridge: the quadrotor simulator of Zaki & Unel eq. (1)-(13) and its MAVLink bridge."""
