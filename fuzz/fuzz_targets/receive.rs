//! What a receiver does with a policy (shared by the policy targets): validate it against limits
//! taken from the policy itself (so the dimension checks pass and the deeper checks run), and if it
//! is accepted, evaluate the control law at the first, a middle, the last and an out-of-range step.

use shared_types::{MAX_DU, MAX_DX, PolicyLimits, PolicyMsg};

pub fn receive(p: &PolicyMsg, max_gain: f64) {
    let limits = PolicyLimits {
        token: p.token,
        dx: p.dx,
        du: p.du,
        horizon: None,
        dt_ns: None,
        max_feedback: max_gain,
        max_feedforward: max_gain,
        ..PolicyLimits::shape_only(0, 0, 0, 0.0)
    };
    if p.validate(&limits, None).is_ok() {
        let (x, eps) = ([0.5; MAX_DX], [0.1; MAX_DU]);
        let mut u = [0.0; MAX_DU];
        for t in [0, p.steps() / 2, p.steps(), usize::MAX] {
            p.control(t, &x, &eps, &mut u);
        }
    }
}
