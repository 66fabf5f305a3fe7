"""Hardware: HyQ's joint boards over CAN.

- ``protocol``: frames, scalings and byte layouts (the 1 kHz struct codec), the bus-load calculator,
  and the DBC (``hyq_can.dbc``) generated from the same table; ``hyq_joint_board.eds`` is a board's
  object dictionary.
- ``master``: python-can buses (one per leg), start-up (heartbeats, SDO identity and configuration,
  NMT, enable sequence), the cyclic exchange, shutdown.
- ``safety``: the supervisor that checks every setpoint and feedback and latches HOLD on any fault.
- ``nodes``: simulated boards (the board side of the protocol) in lock-step with SYNC.
``python -m hyq_cosim.trial`` runs a trial or its rehearsal. A hard-wired e-stop remains mandatory.
"""
