//! `KinovaArm`'s per-cycle calls (`read`, `send_torques`, `mode`, `step`) allocate nothing in the
//! bridge's code, counted with the counting global allocator of this test binary over the stand-in
//! library. The stand-in is a separate Rust shared library with its own allocator, so its own
//! allocations (its call log) are not counted: the vendor's library is outside the bridge's count.

mod common;

use common::{Sdk, home_config, real_profile};
use jaco_bridge::arm::{Arm, ArmMode, ArmReading};
use jaco_bridge::vendor::{DEFAULT_LIBRARY, Vendor};
use shared_types::alloc_count::{CountingAlloc, counted};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn the_per_cycle_calls_do_not_allocate() {
    let sdk = Sdk::new(&home_config());
    let cfg = real_profile();
    let mut arm = sdk.with_env(|| {
        Vendor::load(sdk.path(), DEFAULT_LIBRARY)
            .unwrap()
            .connect(&cfg.arm, 6)
            .unwrap()
    });
    arm.apply_firmware_limits(&cfg.firmware).unwrap();
    arm.set_mode(ArmMode::Torque).unwrap();
    let mut r = ArmReading::zero(6);
    // Small torques for half a second: the arm stays far below the firmware's speed limits.
    let tau = [0.01, -0.01, 0.005, 0.0, 0.0, 0.0];
    let mut g = [0.0; 6];
    let (ok, counts) = counted(|| {
        let mut ok = true;
        for _ in 0..50 {
            ok &= arm.read(&mut r).is_ok();
            ok &= arm.send_torques(&tau).is_ok();
            ok &= arm.mode() == Ok(ArmMode::Torque);
            ok &= arm.read_gravity_free(&mut g).is_ok();
            ok &= matches!(arm.step(), Some(Ok(())));
        }
        ok
    });
    assert!(ok, "a call failed");
    assert_eq!(counts.this_thread, 0, "{counts:?}");
    // The counter counts: one allocation of ours is seen.
    let (_, c) = counted(|| std::hint::black_box(Vec::<u8>::with_capacity(8)));
    assert_eq!(c.this_thread, 1);
    assert_eq!(arm.position_switch().engage(), 1);
}
