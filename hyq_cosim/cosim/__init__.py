"""The co-simulation: the master (Exudyn + actuator FMUs + compiled RCF), scenarios, runs and metrics."""
