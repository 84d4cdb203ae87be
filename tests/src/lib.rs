//! Helpers for the hardware-in-the-loop tests that start the real processes.
