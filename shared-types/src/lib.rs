//! Message types of the actuator link and the learner link.
#![no_std]
