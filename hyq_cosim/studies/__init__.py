"""Studies over many co-simulated runs: the gait map (duty factor x step frequency) and the contact
estimator against the simulator's contacts. Library code: no printing, no global state; the commands in
:mod:`hyq_cosim.commands` wrap them."""
