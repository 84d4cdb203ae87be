//! A simulated [`Arm`] for the bridge's own tests, its cycle benchmark and its allocation test:
//! the bridge's work without the vendor's calls. Unit-inertia joints (τ = q̈), the base's two
//! modes (position mode holds the pose it was entered at), and switches for the faults the
//! bridge must handle. Never used by the `jaco-bridge` binary, which talks to the vendor's
//! library (or the stand-in) through [`crate::vendor`].

use shared_types::MAX_JOINTS;

use crate::arm::{Arm, ArmMode, ArmReading, VendorError};

/// The simulated arm; its fields are the test's to read and set.
#[derive(Debug, Clone)]
pub struct FakeArm {
    /// Joints.
    pub n: usize,
    /// Positions [rad].
    pub q: [f64; MAX_JOINTS],
    /// Velocities [rad/s].
    pub qd: [f64; MAX_JOINTS],
    /// The base's mode.
    pub mode: ArmMode,
    /// The torques in force (torque mode).
    pub tau: [f64; MAX_JOINTS],
    /// Torque commands received.
    pub sends: u64,
    /// Mode switches received: (to position, to torque).
    pub switches: (u64, u64),
    /// Largest |torque| received per joint.
    pub max_abs_tau: [f64; MAX_JOINTS],
    /// Reads so far.
    pub reads: u64,
    /// From this read on (0-based), every read fails with this code.
    pub fail_read_from: Option<(u64, i32)>,
    /// The base leaves torque mode by itself at this read.
    pub firmware_switch_at: Option<u64>,
    /// The next this many switches to position mode fail (code 1022), leaving the mode as it is.
    pub fail_position_switches: u32,
    /// The last torques received (whatever the mode).
    pub last_sent: [f64; MAX_JOINTS],
    /// Whether [`Arm::step`] is supported (the stand-in's stepped clock).
    pub stepped: bool,
    /// Steps taken.
    pub steps: u64,
    /// Seconds per step / read.
    pub dt: f64,
}

impl FakeArm {
    /// An arm of `n` joints at `q0` (the rest 0), in position mode.
    pub fn new(n: usize, q0: &[f64]) -> Self {
        let mut q = [0.0; MAX_JOINTS];
        for (d, s) in q.iter_mut().zip(q0) {
            *d = *s;
        }
        Self {
            n,
            q,
            qd: [0.0; MAX_JOINTS],
            mode: ArmMode::Position,
            tau: [0.0; MAX_JOINTS],
            sends: 0,
            switches: (0, 0),
            max_abs_tau: [0.0; MAX_JOINTS],
            reads: 0,
            fail_read_from: None,
            firmware_switch_at: None,
            fail_position_switches: 0,
            last_sent: [0.0; MAX_JOINTS],
            stepped: false,
            steps: 0,
            dt: 0.01,
        }
    }

    fn advance(&mut self) {
        match self.mode {
            ArmMode::Position => self.qd = [0.0; MAX_JOINTS],
            ArmMode::Torque => {
                for j in 0..self.n.min(MAX_JOINTS) {
                    self.qd[j] += self.tau[j] * self.dt;
                    self.q[j] += self.qd[j] * self.dt;
                }
            }
        }
    }
}

impl Arm for FakeArm {
    fn joints(&self) -> usize {
        self.n
    }

    fn read(&mut self, out: &mut ArmReading) -> Result<(), VendorError> {
        let k = self.reads;
        self.reads += 1;
        if let Some((from, code)) = self.fail_read_from
            && k >= from
        {
            return Err(VendorError {
                call: "GetAngularPosition",
                code,
            });
        }
        if self.firmware_switch_at == Some(k) {
            self.mode = ArmMode::Position;
        }
        if !self.stepped {
            self.advance();
        }
        out.n = self.n;
        out.q = self.q;
        out.qd = self.qd;
        out.tau = self.tau;
        Ok(())
    }

    fn send_torques(&mut self, tau: &[f64]) -> Result<(), VendorError> {
        self.sends += 1;
        self.last_sent = [0.0; MAX_JOINTS];
        for (d, s) in self.last_sent.iter_mut().zip(tau) {
            *d = *s;
        }
        if self.mode == ArmMode::Torque {
            for (j, (d, s)) in self.tau.iter_mut().zip(tau).enumerate() {
                *d = *s;
                if let Some(m) = self.max_abs_tau.get_mut(j) {
                    *m = m.max(s.abs());
                }
            }
        }
        Ok(())
    }

    fn set_mode(&mut self, mode: ArmMode) -> Result<(), VendorError> {
        if mode == ArmMode::Position && self.fail_position_switches > 0 {
            self.fail_position_switches -= 1;
            return Err(VendorError {
                call: "SwitchTrajectoryTorque",
                code: 1022,
            });
        }
        match mode {
            ArmMode::Position => {
                self.switches.0 += 1;
                self.tau = [0.0; MAX_JOINTS];
            }
            ArmMode::Torque => self.switches.1 += 1,
        }
        self.mode = mode;
        Ok(())
    }

    fn mode(&mut self) -> Result<ArmMode, VendorError> {
        Ok(self.mode)
    }

    fn step(&mut self) -> Option<Result<(), VendorError>> {
        if !self.stepped {
            return None;
        }
        self.steps += 1;
        self.advance();
        Some(Ok(()))
    }
}

/// The Jaco 2 pose the fake core starts at [rad] (joints 2 and 3 inside their limits).
pub const FAKE_Q0: [f64; 6] = [0.0, 3.1, 3.1, 0.0, 0.0, 0.0];

/// Wide limits for the fake core (torque 10 N·m, speed 2 rad/s, a 4 m box), with the given stale
/// time [ms].
pub fn fake_limits(stale_command_ms: f64) -> crate::config::LimitsConfig {
    crate::config::LimitsConfig {
        torque_max: vec![10.0; 6],
        velocity_max: vec![2.0; 6],
        position_margin: 0.05,
        workspace_min: [-2.0, -2.0, -1.0],
        workspace_max: [2.0, 2.0, 2.0],
        stale_command_ms,
    }
}

/// A bridge core over a 6-joint [`FakeArm`] at [`FAKE_Q0`], the shipped Jaco 2 model and
/// [`fake_limits`]: what the bridge's tests, its benchmark and its allocation test run.
///
/// # Panics
/// If the shipped model or the limits do not load (a test fixture).
pub fn fake_core(
    stale_command_ms: f64,
    token: u64,
    dry_run: bool,
) -> crate::serve::BridgeCore<FakeArm> {
    let chain = robot_model::builtin::load("jaco2")
        .and_then(|m| m.fixed_chain())
        .expect("the shipped Jaco 2 model");
    let limits = crate::safety::SafetyLimits::new(&fake_limits(stale_command_ms), chain)
        .expect("the fake core's limits");
    crate::serve::BridgeCore::new(
        FakeArm::new(6, &FAKE_Q0),
        crate::safety::Safety::new(limits, token),
        dry_run,
        false,
    )
}
