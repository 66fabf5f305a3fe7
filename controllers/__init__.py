"""Controllers (not yet implemented): the Reactive Controller Framework in CasADi (gait generator,
kinematics and dynamics, impedance profile, trunk controller), its generated C code and FMU."""
