"""HyQ's description: the URDF (the single source of its numbers) and the robot spec derived from it."""
