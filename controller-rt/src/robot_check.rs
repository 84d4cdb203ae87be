//! The start-up check that the controller and the plant describe the same robot.
//!
//! The plant side publishes its [`RobotDescription`] on `<prefix>/robot` (with history, so a
//! controller that starts later gets it). Before its first tick, a controller whose configuration
//! names a robot model (`[robot] model`) waits up to `robot.wait_for_description` seconds for it
//! and compares it with its own model ([`robot_model::compare`]). A difference, and also a plant
//! that publishes no description in that time, refuses the run: the end-effector points in the
//! state would be computed on another robot than the one that moves, so the controller exits
//! with code 2 naming the difference (or the missing description). A configuration without
//! `[robot]` has no model to compare (and no end-effector points): the check is skipped.

use core::fmt;
use std::time::{Duration, Instant};

use robot_model::Difference;
use shared_types::RobotDescription;
use shared_types::link::{Link, LinkError};

/// Why the controller will not run on this plant.
#[derive(Debug, Clone)]
pub enum RobotCheckError {
    /// The plant's robot differs from the controller's model.
    Differs {
        /// The first difference.
        difference: Difference,
        /// The plant's model name.
        plant: String,
        /// The controller's model name.
        controller: String,
    },
    /// No description arrived within the wait.
    NotPublished {
        /// The service that was read.
        service: String,
        /// How long the controller waited \[s\].
        waited_s: f64,
    },
    /// The link failed while reading the description.
    Link(LinkError),
    /// A stop (SIGINT, SIGTERM) came during the wait.
    Interrupted,
}

impl RobotCheckError {
    /// Whether the error is the plant's fault as configured (a different robot, or none
    /// published): bad input, exit 2. A link failure is a failure, and an interrupt an interrupt.
    pub fn is_bad_input(&self) -> bool {
        matches!(self, Self::Differs { .. } | Self::NotPublished { .. })
    }
}

impl fmt::Display for RobotCheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Differs {
                difference,
                plant,
                controller,
            } => write!(
                f,
                "robot model differs from the plant's: {difference} (plant model {plant:?}, controller model {controller:?})"
            ),
            Self::NotPublished { service, waited_s } => write!(
                f,
                "the plant published no robot description on {service} within {waited_s:.1} s \
                 (robot.wait_for_description); refusing to run without checking that the plant \
                 is the robot of robot.model"
            ),
            Self::Link(e) => write!(f, "reading the plant's robot description: {e}"),
            Self::Interrupted => {
                write!(f, "stopped while waiting for the plant's robot description")
            }
        }
    }
}

impl std::error::Error for RobotCheckError {}

/// Waits up to `wait` for the plant's description on `link` (giving up early when `stop` says
/// so) and compares it with `ours`.
pub fn check_plant_robot(
    link: &Link,
    ours: &RobotDescription,
    wait: Duration,
    stop: impl Fn() -> bool,
) -> Result<(), RobotCheckError> {
    let sub = link
        .subscriber::<RobotDescription>()
        .map_err(RobotCheckError::Link)?;
    let start = Instant::now();
    loop {
        if let Some(sample) = sub.receive().map_err(RobotCheckError::Link)? {
            let theirs: RobotDescription = *sample;
            return match robot_model::compare(&theirs, ours) {
                None => Ok(()),
                Some(difference) => Err(RobotCheckError::Differs {
                    difference,
                    plant: theirs.name_str().to_string(),
                    controller: ours.name_str().to_string(),
                }),
            };
        }
        if stop() {
            return Err(RobotCheckError::Interrupted);
        }
        if start.elapsed() >= wait {
            return Err(RobotCheckError::NotPublished {
                service: sub.name().to_string(),
                waited_s: start.elapsed().as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
