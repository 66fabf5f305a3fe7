"""Actuators: HyQ's cylinder linkage kinematics (``linkage``) so far.

Still to come (issue 3): the actuator port contract, loading and fast stepping of FMU groups, port maps for
third-party FMUs and the actuator sets that say which FMU drives which joint.
"""
