"""Actuators (not yet implemented): the actuator port contract, loading and fast stepping of FMU groups,
port maps for third-party FMUs, HyQ's cylinder linkage kinematics and the actuator sets that say which
FMU drives which joint."""
