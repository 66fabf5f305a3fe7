"""Learning runs: PI² (and relatives from ``learning``) against the co-simulation, parallel and resumable."""
