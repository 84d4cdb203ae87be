//! A C-callable no_std library over shared-types: validates a policy and evaluates one step.
#![no_std]

use shared_types::{PolicyLimits, PolicyMsg};

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    loop {}
}

/// Validates `p` (returns the rejection code, 0 = accepted) and evaluates step 0 into `u`.
///
/// # Safety
/// `p` points to a valid `PolicyMsg`, `x` to `dx` doubles, `eps` and `u` to `du` doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn armlearn_check_policy(
    p: *const PolicyMsg,
    x: *const f64,
    eps: *const f64,
    u: *mut f64,
) -> u32 {
    // SAFETY: by the caller's contract.
    let p = unsafe { &*p };
    let limits = PolicyLimits {
        token: p.token,
        dx: p.dx,
        du: p.du,
        horizon: None,
        dt_ns: None,
        max_feedback: 1e6,
        max_feedforward: 1e6,
        ..PolicyLimits::shape_only(0, 0, 0, 0.0)
    };
    if let Err(e) = p.validate(&limits, None) {
        return e.code();
    }
    let (dx, du) = (p.dx as usize, p.du as usize);
    // SAFETY: by the caller's contract.
    let (x, eps, u) = unsafe {
        (
            core::slice::from_raw_parts(x, dx),
            core::slice::from_raw_parts(eps, du),
            core::slice::from_raw_parts_mut(u, du),
        )
    };
    p.control(0, x, eps, u);
    let mut buf = [0u8; 64];
    let _ = shared_types::encode::encode_policy(p, &mut buf);
    0
}
