//! Simulated arms that stand in for the hardware on the actuator link.
