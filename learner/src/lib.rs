//! The offline learner: dynamics fitting, trajectory optimisation and the learning loop.
