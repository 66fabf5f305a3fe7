"""Trials over CAN: the RCF on HyQ's joint boards, or a rehearsal against the simulated robot."""
