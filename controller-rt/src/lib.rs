//! The fixed-rate executor that runs time-varying linear-Gaussian gains on the arm.
