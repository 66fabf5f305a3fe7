"""Hardware (not yet implemented): the CAN protocol (EDS/DBC), bus master, safety supervisor and simulated
actuator nodes for trials on the real HyQ."""
