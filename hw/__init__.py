"""Hardware: a robot's joint boards over CAN (HyQ: 12 boards, one bus per leg). Stands alone: the robot's
numbers (joint ranges, torque limit, hold gains, names) come from the caller (``safety.Limits``,
``safety.Layout``); nothing here imports ``hyq_cosim``.

- ``protocol``: frames, scalings and byte layouts (the cyclic struct codec), the 4 ms schedule and its
  per-window bus budget, and the DBC (``hyq_can.dbc``) generated from the same table;
  ``hyq_joint_board.eds`` is a board's object dictionary.
- ``master``: ``BusMaster`` (a context manager): start-up (heartbeats, SDO identity and configuration,
  NMT, enable sequence), the cyclic loop ``run()`` whose every exit holds every board, the shutdown.
- ``safety``: the supervisor that checks every setpoint and feedback and latches HOLD on any fault.
- ``nodes``: simulated boards, the board side of the protocol as a specification for the firmware.
- ``realtime``: the master's clocks (wall clock or lock-step), GC/SCHED_FIFO/mlock, cycle statistics.
- ``bench``: ``measure_realtime()``, the real-time loop on this machine.

``python -m hyq_cosim.trial`` runs a trial or its rehearsal. A hard-wired e-stop remains mandatory.
"""
