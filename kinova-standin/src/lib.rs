//! A stand-in for the Kinova Gen2 command layer (`USBCommandLayerUbuntu.so`): a shared library
//! that exports the vendor API's C symbols (every name in [`kinova_api::BRIDGE_SYMBOLS`], with the
//! signatures of kinova-api's aliases, checked at compile time) plus [`ArmlearnStandInStep`],
//! behind which runs sim-plant's Jaco 2 with the vendor's conventions.
//!
//! - Configuration: the TOML file named by `KINOVA_STANDIN_CONFIG`, read by [`InitAPI`]
//!   ([`config::Settings`]); a bad file prints `kinova-standin: <file>: <field>: <what>` and
//!   `InitAPI` returns 2001 (ERROR_INIT_API).
//! - The base loop: 100 Hz; a background thread (`clock = "wall"`, started by `InitAPI`) or
//!   [`ArmlearnStandInStep`] (`clock = "stepped"`). A torque command received during period k acts
//!   over period k+1.
//! - Every call is logged (`call_log`), one JSON line, before it returns.
//! - The disturbances (`admin_prefix`): at the start of every period the base loop reads the
//!   simulation-only admin service and the controller's step messages, with `sim-plant serve`'s
//!   rules ([`sim_plant::disturb`]): `Impulse`, `Payload`, `ClearFaults`; other ops `UnknownOp`.
//! - No exported function panics or unwinds into C: each runs under `catch_unwind` and returns
//!   666 (UNKNOWN_ERROR) if something panicked. One mutex around the state: the caller's threads
//!   and the base loop share it (the vendor side, not a real-time path).

use std::ffi::{c_char, c_float, c_int, c_uint};
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use kinova_api::{
    AngularInfo, AngularPosition, COMMAND_SIZE, ERROR_API_NOT_INITIALIZED, ERROR_INIT_API,
    ERROR_INVALID_PARAM, ERROR_LIBUSB_NO_DEVICE, ERROR_LOAD_COMM_DLL, ERROR_NO_DEVICE_FOUND,
    ERROR_NOT_INITIALIZED, KinovaDevice, MAX_ACTUATORS, NO_ERROR_KINOVA, POSITION, TORQUE,
    UNKNOWN_ERROR,
};

pub mod base;
pub mod calllog;
pub mod config;

use base::{Base, Event};
use calllog::{Args, CallLog};
use config::{Clock, PERIOD_MS, Settings};

/// The environment variable naming the configuration file.
pub const CONFIG_ENV: &str = "KINOVA_STANDIN_CONFIG";

/// The API version `GetAPIVersion` reports (the Gen2 SDK's 5.2.0).
pub const API_VERSION: [c_int; 3] = [5, 2, 0];
/// The firmware version `GetDevices` reports.
pub const FIRMWARE_VERSION: [c_int; 3] = [6, 2, 5];

/// The state between `InitAPI` and `CloseAPI`.
struct Api {
    settings: Settings,
    /// `None`: `faults.no_device`.
    base: Option<Base>,
    fail_passed: Vec<u64>,
    fail_failed: Vec<u64>,
    slow_seen: Vec<u64>,
    slow_done: Vec<u64>,
    control_started: bool,
    angular_control: bool,
    /// The simulation failed (a physics error): the base went to position mode (if it could)
    /// and every later call answers 666.
    fault: bool,
    /// Tests: the next period fails as a physics error would.
    #[cfg(test)]
    inject_fault: bool,
    /// Firmware events not yet logged (period, event, the mode after it).
    pending: Vec<(u64, Event, &'static str)>,
    /// This session's number (the admin ports of a thread belong to one session).
    session: u64,
    /// The admin ports could not be opened (said once; not retried in this session).
    admin_failed: bool,
}

/// Sessions started (`InitAPI` calls that built an [`Api`]).
static SESSIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// The admin service and the step messages (`admin_prefix`), opened by the thread that runs
/// the base loop (iceoryx2's ports stay on the thread that made them): the wall clock's thread,
/// or the caller of [`ArmlearnStandInStep`].
struct AdminPorts {
    session: u64,
    _link: shared_types::link::Link,
    admin_in: shared_types::link::Sub<shared_types::AdminMsg>,
    admin_out: shared_types::link::Pub<shared_types::AdminMsg>,
    steps: shared_types::link::Sub<shared_types::StepMsg>,
}

impl AdminPorts {
    fn open(prefix: &str, session: u64) -> Result<Self, shared_types::link::LinkError> {
        let link = shared_types::link::Link::open(prefix, "kinova-standin")?;
        Ok(Self {
            session,
            admin_in: link.subscriber()?,
            admin_out: link.publisher()?,
            steps: link.subscriber()?,
            _link: link,
        })
    }
}

thread_local! {
    static ADMIN: std::cell::RefCell<Option<AdminPorts>> = const { std::cell::RefCell::new(None) };
}

impl Api {
    fn new(settings: Settings, base: Option<Base>) -> Api {
        let (f, s) = (settings.faults.fail.len(), settings.faults.slow.len());
        Api {
            settings,
            base,
            fail_passed: vec![0; f],
            fail_failed: vec![0; f],
            slow_seen: vec![0; s],
            slow_done: vec![0; s],
            control_started: false,
            angular_control: false,
            fault: false,
            #[cfg(test)]
            inject_fault: false,
            pending: Vec::new(),
            session: SESSIONS.fetch_add(1, Ordering::Relaxed) + 1,
            admin_failed: false,
        }
    }

    /// The start of a base-loop period with `admin_prefix`: the admin requests (each acked with
    /// `state_seq` = the periods completed so far), then the step messages.
    fn read_admin(&mut self) {
        let Api {
            settings,
            base,
            session,
            admin_failed,
            ..
        } = self;
        let (Some(prefix), Some(b)) = (settings.admin_prefix.as_deref(), base.as_mut()) else {
            return;
        };
        if *admin_failed {
            return;
        }
        ADMIN.with(|cell| {
            let mut slot = cell.borrow_mut();
            if slot.as_ref().is_none_or(|p| p.session != *session) {
                *slot = None;
                match AdminPorts::open(prefix, *session) {
                    Ok(p) => *slot = Some(p),
                    Err(e) => {
                        eprintln!("kinova-standin: admin_prefix {prefix:?}: {e}");
                        *admin_failed = true;
                        return;
                    }
                }
            }
            let Some(p) = slot.as_mut() else { return };
            let (admin_in, admin_out, steps) = (&p.admin_in, &p.admin_out, &p.steps);
            let drained = admin_in.drain(|m| {
                if m.is_request() {
                    let mut ack = *m;
                    ack.status = b.admin(m) as u32;
                    ack.state_seq = b.period();
                    if let Err(e) = admin_out.send(&ack) {
                        eprintln!("kinova-standin: the admin ack: {e}");
                    }
                }
            });
            let drained = drained.and_then(|_| steps.drain(|s| b.step_message(s)));
            if let Err(e) = drained {
                eprintln!("kinova-standin: admin_prefix {prefix:?}: {e}");
                *admin_failed = true;
            }
        });
    }

    /// The code a fail rule gives this call, if any (and counts it).
    fn fail_code(&mut self, call: &str) -> Option<c_int> {
        let mut code = None;
        for (i, r) in self.settings.faults.fail.iter().enumerate() {
            if r.call != call {
                continue;
            }
            let failing = self.fail_passed[i] >= r.after
                && (r.times == 0 || self.fail_failed[i] < r.times)
                && code.is_none();
            if failing {
                self.fail_failed[i] += 1;
                code = Some(r.code);
            } else {
                self.fail_passed[i] += 1;
            }
        }
        code
    }

    /// The extra time a slow rule gives this call (and counts it).
    fn slow_delay(&mut self, call: &str) -> u64 {
        let mut ms = 0;
        for (i, r) in self.settings.faults.slow.iter().enumerate() {
            if r.call != call {
                continue;
            }
            self.slow_seen[i] += 1;
            if self.slow_seen[i] > r.after && (r.times == 0 || self.slow_done[i] < r.times) {
                self.slow_done[i] += 1;
                ms += r.ms;
            }
        }
        ms
    }

    fn mode_str(&self) -> &'static str {
        match &self.base {
            Some(b) if b.mode() == TORQUE => "torque",
            Some(_) => "position",
            None => "none",
        }
    }

    fn period(&self) -> u64 {
        self.base.as_ref().map_or(0, Base::period)
    }

    /// One base-loop period (the wall-clock thread or the step). A failure of the simulation
    /// is a fault: logged as a `firmware` event `fault`, the base to position mode if it can,
    /// nothing simulated any more; the error is returned once.
    fn tick(&mut self) -> Result<(), String> {
        if self.fault {
            return Ok(());
        }
        self.read_admin();
        let Some(b) = &mut self.base else {
            return Ok(());
        };
        #[cfg(test)]
        let injected = std::mem::take(&mut self.inject_fault);
        #[cfg(not(test))]
        let injected = false;
        let result = if injected {
            Err("the physics: an injected fault".to_string())
        } else {
            b.tick()
        };
        let event = match result {
            Ok(e) => e,
            Err(e) => {
                self.fault = true;
                let _ = b.switch(POSITION);
                let mode = if b.mode() == TORQUE {
                    "torque"
                } else {
                    "position"
                };
                self.pending.push((b.period(), Event::Fault, mode));
                return Err(e);
            }
        };
        if let Some(e) = event {
            let mode = if b.mode() == TORQUE {
                "torque"
            } else {
                "position"
            };
            self.pending.push((b.period(), e, mode));
        }
        Ok(())
    }
}

/// The `InitAPI` fail rules' counters, kept across sessions (`faults.fail` as they applied, and
/// per rule: calls passed, calls failed), so that `after ≥ 1` lets a first connection succeed
/// and fails a reconnection.
type InitCounters = (Vec<config::FailRule>, Vec<u64>, Vec<u64>);

struct Global {
    api: Option<Api>,
    init_counters: Option<InitCounters>,
    log: CallLog,
    seq: u64,
    thread: Option<(Arc<AtomicBool>, JoinHandle<()>)>,
}

impl Global {
    /// Logs the firmware's own mode changes, then the call.
    fn log_call(&mut self, call: &str, ret: c_int, args: &Args) {
        let (period, mode) = self
            .api
            .as_ref()
            .map_or((0, "none"), |a| (a.period(), a.mode_str()));
        if let Some(api) = &mut self.api {
            for (p, e, m) in api.pending.drain(..) {
                let ev = Args {
                    event: Some(e.as_str()),
                    ..Args::default()
                };
                self.log
                    .write(self.seq, p, "firmware", NO_ERROR_KINOVA, m, &ev);
                self.seq += 1;
            }
        }
        if !call.is_empty() {
            self.log.write(self.seq, period, call, ret, mode, args);
            self.seq += 1;
        }
    }
}

static GLOBAL: Mutex<Global> = Mutex::new(Global {
    api: None,
    init_counters: None,
    log: CallLog::none(),
    seq: 0,
    thread: None,
});

fn lock() -> MutexGuard<'static, Global> {
    GLOBAL.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Runs `f`, turning a panic into UNKNOWN_ERROR (666): nothing unwinds into C. A call that
/// panicked is still logged (its line has ret 666).
fn guard(name: &'static str, f: impl FnOnce() -> c_int) -> c_int {
    match std::panic::catch_unwind(AssertUnwindSafe(f)) {
        Ok(ret) => ret,
        Err(_) => {
            // The panicking call's lock guard was dropped while unwinding; a poisoned lock is
            // taken as it is.
            let _ = std::panic::catch_unwind(AssertUnwindSafe(|| {
                lock().log_call(name, UNKNOWN_ERROR, &Args::default())
            }));
            UNKNOWN_ERROR
        }
    }
}

/// One ordinary call: not initialised → 2101; a slow rule sleeps (without the lock); the device
/// gone → 1011; a fail rule's code; else `body`. Logged before it returns.
fn call(name: &'static str, body: impl FnOnce(&mut Api, &mut Args) -> c_int) -> c_int {
    call_logging(name, None, body)
}

/// [`call`] with the int/float argument `arg` logged whatever the answer (a refused call too).
fn call_logging(
    name: &'static str,
    arg: Option<f64>,
    body: impl FnOnce(&mut Api, &mut Args) -> c_int,
) -> c_int {
    guard(name, || {
        let mut g = lock();
        let delay = match &mut g.api {
            Some(api) => api.slow_delay(name),
            None => 0,
        };
        if delay > 0 {
            drop(g);
            std::thread::sleep(Duration::from_millis(delay));
            g = lock();
        }
        let mut args = Args {
            arg,
            ..Args::default()
        };
        let ret = match &mut g.api {
            None => ERROR_API_NOT_INITIALIZED,
            Some(api) if api.base.as_ref().is_some_and(Base::gone) => ERROR_LIBUSB_NO_DEVICE,
            Some(api) if api.fault => UNKNOWN_ERROR,
            Some(api) => match api.fail_code(name) {
                Some(code) => code,
                None => body(api, &mut args),
            },
        };
        g.log_call(name, ret, &args);
        ret
    })
}

/// [`call`] on a present device (`faults.no_device`: 1015).
fn call_base(name: &'static str, body: impl FnOnce(&mut Base, &mut Args) -> c_int) -> c_int {
    call(name, |api, args| match &mut api.base {
        Some(b) => body(b, args),
        None => ERROR_NO_DEVICE_FOUND,
    })
}

#[cfg(test)]
thread_local! {
    /// Tests name the configuration file here instead of the environment.
    static TEST_CONFIG: std::cell::RefCell<Option<Option<PathBuf>>> = const { std::cell::RefCell::new(None) };
}

fn config_path() -> Option<PathBuf> {
    #[cfg(test)]
    if let Some(p) = TEST_CONFIG.with(|c| c.borrow().clone()) {
        return p;
    }
    std::env::var_os(CONFIG_ENV).map(PathBuf::from)
}

/// Stops the wall-clock thread, if one runs (joined without the lock held).
fn stop_base_loop() {
    let t = lock().thread.take();
    if let Some((stop, handle)) = t {
        stop.store(true, Ordering::Release);
        let _ = handle.join();
    }
}

/// The wall clock: one period per 10 ms of CLOCK_MONOTONIC; after a stall of more than 10
/// periods it resynchronises rather than running a burst.
fn base_loop(stop: Arc<AtomicBool>) {
    let period = Duration::from_millis(PERIOD_MS);
    let mut next = Instant::now() + period;
    let mut reported = false;
    while !stop.load(Ordering::Acquire) {
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
        if stop.load(Ordering::Acquire) {
            break;
        }
        {
            let mut g = lock();
            if let Some(api) = &mut g.api {
                if let Err(e) = api.tick()
                    && !reported
                {
                    eprintln!(
                        "kinova-standin: the base loop: {e} (the base is faulted: every call answers 666)"
                    );
                    reported = true;
                }
                g.log_call("", NO_ERROR_KINOVA, &Args::default());
            }
        }
        next += period;
        let now = Instant::now();
        if now > next + 10 * period {
            next = now + period;
        }
    }
}

fn init_api() -> c_int {
    stop_base_loop();
    let mut g = lock();
    g.api = None;
    g.seq = 0;
    // Not the previous session's file: until this one's log is open, nothing is logged.
    g.log = CallLog::none();
    let path = config_path();
    let settings = match &path {
        None => Settings::defaults(),
        Some(p) => Settings::load(p),
    };
    let settings = match settings {
        Ok(s) => s,
        Err(e) => {
            eprintln!("kinova-standin: {e}");
            return ERROR_INIT_API;
        }
    };
    g.log = match &settings.call_log {
        None => CallLog::none(),
        Some(log) => match CallLog::open(log) {
            Ok(l) => l,
            Err(e) => {
                let file = path
                    .as_ref()
                    .map_or(String::new(), |p| p.display().to_string());
                eprintln!(
                    "kinova-standin: {file}: call_log: cannot open {}: {e}",
                    log.display()
                );
                return ERROR_INIT_API;
            }
        },
    };
    let mut api = Api::new(settings, None);
    let delay = api.slow_delay("InitAPI");
    if delay > 0 {
        std::thread::sleep(Duration::from_millis(delay));
    }
    // The InitAPI rules count across sessions while the rules stay the same.
    if let Some((rules, passed, failed)) = &g.init_counters
        && *rules == api.settings.faults.fail
    {
        for (i, r) in rules.iter().enumerate() {
            if r.call == "InitAPI" {
                api.fail_passed[i] = passed[i];
                api.fail_failed[i] = failed[i];
            }
        }
    }
    let init_fail = api.fail_code("InitAPI");
    g.init_counters = Some((
        api.settings.faults.fail.clone(),
        api.fail_passed.clone(),
        api.fail_failed.clone(),
    ));
    let ret = if let Some(code) = init_fail {
        code
    } else if api.settings.faults.comm_layer_missing {
        ERROR_LOAD_COMM_DLL
    } else if api.settings.faults.no_device {
        g.api = Some(api);
        ERROR_NO_DEVICE_FOUND
    } else {
        match Base::new(&api.settings) {
            Ok(b) => {
                api.base = Some(b);
                let wall = api.settings.clock == Clock::Wall;
                g.api = Some(api);
                if wall {
                    let stop = Arc::new(AtomicBool::new(false));
                    let s = Arc::clone(&stop);
                    match std::thread::Builder::new()
                        .name("kinova-base".into())
                        .spawn(move || base_loop(s))
                    {
                        Ok(h) => g.thread = Some((stop, h)),
                        Err(e) => {
                            eprintln!("kinova-standin: cannot start the base loop: {e}");
                            g.api = None;
                        }
                    }
                }
                if g.api.is_some() {
                    NO_ERROR_KINOVA
                } else {
                    ERROR_INIT_API
                }
            }
            Err(e) => {
                eprintln!("kinova-standin: {e}");
                ERROR_INIT_API
            }
        }
    };
    g.log_call("InitAPI", ret, &Args::default());
    ret
}

/// `int InitAPI(void)`: reads the configuration, builds the simulated arm (position mode, holding
/// its initial pose) and starts the base loop (wall clock). Faults: 1015 (`no_device`), 2002
/// (`comm_layer_missing`); a bad configuration file: 2001.
#[unsafe(no_mangle)]
pub extern "C" fn InitAPI() -> c_int {
    guard("InitAPI", init_api)
}

/// `int CloseAPI(void)`: stops the base loop and drops the arm (the call log stays open, so later
/// calls, answered 2101, are still recorded).
#[unsafe(no_mangle)]
pub extern "C" fn CloseAPI() -> c_int {
    guard("CloseAPI", || {
        stop_base_loop();
        let mut g = lock();
        let ret = match &mut g.api {
            None => ERROR_API_NOT_INITIALIZED,
            Some(api) if api.base.as_ref().is_some_and(Base::gone) => ERROR_LIBUSB_NO_DEVICE,
            Some(api) => api.fail_code("CloseAPI").unwrap_or(NO_ERROR_KINOVA),
        };
        g.log_call("CloseAPI", ret, &Args::default());
        g.api = None;
        // A stepping caller's admin ports (the wall clock's went with its thread).
        ADMIN.with(|c| c.borrow_mut().take());
        ret
    })
}

/// `int RefresDevicesList(void)` (sic).
#[unsafe(no_mangle)]
pub extern "C" fn RefresDevicesList() -> c_int {
    call("RefresDevicesList", |_, _| NO_ERROR_KINOVA)
}

fn device_of(s: &Settings) -> KinovaDevice {
    let mut d = KinovaDevice::ZERO;
    for (o, b) in d.SerialNumber.iter_mut().zip(s.serial.bytes()) {
        *o = b as c_char;
    }
    for (o, b) in d.Model.iter_mut().zip(s.model().bytes()) {
        *o = b as c_char;
    }
    [d.VersionMajor, d.VersionMinor, d.VersionRelease] = FIRMWARE_VERSION;
    d.DeviceType = s.device_type;
    d
}

/// `int GetDevices(KinovaDevice devices[20], int *result)`: the number of arms (1; 0 with
/// `no_device`), `*result` the return code. A null pointer: 2100 (and `*result` 2100 if it is
/// not the null one).
///
/// # Safety
/// `devices` must point to at least one writable `KinovaDevice` (the API's contract: 20),
/// `result` to a writable `int`, or be null.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetDevices(devices: *mut KinovaDevice, result: *mut c_int) -> c_int {
    let mut count = 0;
    let code = call("GetDevices", |api, args| {
        if devices.is_null() || result.is_null() {
            return ERROR_INVALID_PARAM;
        }
        if api.base.is_some() {
            // SAFETY: non-null, and the caller provides at least one element (contract above).
            unsafe { devices.write(device_of(&api.settings)) };
            count = 1;
        }
        args.arg = Some(f64::from(count));
        NO_ERROR_KINOVA
    });
    if !result.is_null() {
        // SAFETY: non-null and writable (contract above).
        unsafe { result.write(code) };
    }
    if code == NO_ERROR_KINOVA {
        count
    } else if result.is_null() {
        code
    } else {
        0
    }
}

/// `int SetActiveDevice(KinovaDevice)`: 1 for our serial number, else 1015.
#[unsafe(no_mangle)]
pub extern "C" fn SetActiveDevice(device: KinovaDevice) -> c_int {
    call("SetActiveDevice", |api, _| {
        let ours = device_of(&api.settings);
        if api.base.is_some() && device.SerialNumber == ours.SerialNumber {
            NO_ERROR_KINOVA
        } else {
            ERROR_NO_DEVICE_FOUND
        }
    })
}

/// `int StartControlAPI(void)`.
#[unsafe(no_mangle)]
pub extern "C" fn StartControlAPI() -> c_int {
    call("StartControlAPI", |api, _| {
        api.control_started = true;
        NO_ERROR_KINOVA
    })
}

/// `int StopControlAPI(void)`: the API gives up control. The mode is left as it is (nothing
/// documents the vendor's library switching to position mode here, so the stand-in does not
/// forgive a caller that forgets to): a caller leaves torque mode itself first.
#[unsafe(no_mangle)]
pub extern "C" fn StopControlAPI() -> c_int {
    call("StopControlAPI", |api, _| {
        api.control_started = false;
        match &api.base {
            Some(_) => NO_ERROR_KINOVA,
            None => ERROR_NO_DEVICE_FOUND,
        }
    })
}

/// `int SetAngularControl(void)`.
#[unsafe(no_mangle)]
pub extern "C" fn SetAngularControl() -> c_int {
    call("SetAngularControl", |api, _| {
        api.angular_control = true;
        NO_ERROR_KINOVA
    })
}

/// Writes the first joints of `v` into `*out` (fingers zero), logging them.
///
/// # Safety
/// `out` non-null and writable.
unsafe fn put(out: *mut AngularPosition, v: [f32; MAX_ACTUATORS], n: usize, args: &mut Args) {
    let mut a = [0.0; MAX_ACTUATORS];
    a[..n].copy_from_slice(&v[..n]);
    args.values = Some(a[..n].to_vec());
    let p = AngularPosition {
        Actuators: AngularInfo::from_array(a),
        ..AngularPosition::default()
    };
    // SAFETY: non-null and writable (the caller's contract).
    unsafe { out.write(p) };
}

fn getter(
    name: &'static str,
    out: *mut AngularPosition,
    f: impl FnOnce(&Base, bool) -> [f32; MAX_ACTUATORS],
) -> c_int {
    call(name, |api, args| {
        let wrapped = api.settings.velocity_wrapped;
        let Some(b) = &api.base else {
            return ERROR_NO_DEVICE_FOUND;
        };
        if out.is_null() {
            return ERROR_INVALID_PARAM;
        }
        // SAFETY: non-null; the exported getters' callers pass a writable AngularPosition.
        unsafe { put(out, f(b, wrapped), b.joints(), args) };
        NO_ERROR_KINOVA
    })
}

/// `int GetAngularPosition(AngularPosition *)`: joint angles [deg].
///
/// # Safety
/// `out` must be null or point to a writable `AngularPosition`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetAngularPosition(out: *mut AngularPosition) -> c_int {
    getter("GetAngularPosition", out, |b, _| b.reading().q_deg)
}

/// `int GetAngularVelocity(AngularPosition *)`: joint velocities [°/s], in the 0..180 / 360..181
/// encoding when `velocity_wrapped`.
///
/// # Safety
/// `out` must be null or point to a writable `AngularPosition`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetAngularVelocity(out: *mut AngularPosition) -> c_int {
    getter("GetAngularVelocity", out, |b, wrapped| {
        let mut v = b.reading().qd_deg;
        if wrapped {
            for x in &mut v[..b.joints()] {
                *x = kinova_api::encode_velocity_deg(*x);
            }
        }
        v
    })
}

/// `int GetAngularForce(AngularPosition *)`: the joint torques [N·m], gravity included.
///
/// # Safety
/// `out` must be null or point to a writable `AngularPosition`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetAngularForce(out: *mut AngularPosition) -> c_int {
    getter("GetAngularForce", out, |b, _| b.reading().tau)
}

/// `int GetAngularForceGravityFree(AngularPosition *)`: the joint torques without gravity [N·m].
///
/// # Safety
/// `out` must be null or point to a writable `AngularPosition`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetAngularForceGravityFree(out: *mut AngularPosition) -> c_int {
    getter("GetAngularForceGravityFree", out, |b, _| {
        b.reading().tau_gravity_free
    })
}

/// `int GetAngularCommand(AngularPosition *)`: in torque mode the torque command in force
/// [N·m], in position mode the pose held [deg].
///
/// # Safety
/// `out` must be null or point to a writable `AngularPosition`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetAngularCommand(out: *mut AngularPosition) -> c_int {
    getter("GetAngularCommand", out, |b, _| {
        if b.mode() == TORQUE {
            b.latest_command()
        } else {
            b.hold_pose_deg()
        }
    })
}

/// `int SwitchTrajectoryTorque(GENERALCONTROL_TYPE)`: 0 position (holds the pose where it is),
/// 1 torque (a zero command over gravity compensation until the first command; 1010, refused,
/// outside `StartControlAPI` … `StopControlAPI`); else 2100.
#[unsafe(no_mangle)]
pub extern "C" fn SwitchTrajectoryTorque(mode: c_int) -> c_int {
    // The mode asked for is logged also when the call is refused (the device gone, a fail rule).
    call_logging(
        "SwitchTrajectoryTorque",
        Some(f64::from(mode)),
        |api, args| match &mut api.base {
            Some(_) if !api.control_started && mode == TORQUE => ERROR_NOT_INITIALIZED,
            Some(b) => switch_body(b, mode, args),
            None => ERROR_NO_DEVICE_FOUND,
        },
    )
}

fn switch_body(b: &mut Base, mode: c_int, args: &mut Args) -> c_int {
    args.arg = Some(f64::from(mode));
    if mode != POSITION && mode != TORQUE {
        return ERROR_INVALID_PARAM;
    }
    match b.switch(mode) {
        Ok(()) => NO_ERROR_KINOVA,
        Err(e) => {
            eprintln!("kinova-standin: {e}");
            UNKNOWN_ERROR
        }
    }
}

/// `int GetTrajectoryTorqueMode(int *)`: 0 position, 1 torque.
///
/// # Safety
/// `out` must be null or point to a writable `int`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetTrajectoryTorqueMode(out: *mut c_int) -> c_int {
    call_base("GetTrajectoryTorqueMode", |b, args| {
        if out.is_null() {
            return ERROR_INVALID_PARAM;
        }
        args.arg = Some(f64::from(b.mode()));
        // SAFETY: non-null and writable (contract above).
        unsafe { out.write(b.mode()) };
        NO_ERROR_KINOVA
    })
}

fn int_setter(name: &'static str, v: c_int, ok: bool, f: impl FnOnce(&mut Base)) -> c_int {
    call_base(name, |b, args| {
        args.arg = Some(f64::from(v));
        if !ok {
            return ERROR_INVALID_PARAM;
        }
        f(b);
        NO_ERROR_KINOVA
    })
}

/// `int SetTorqueControlType(TORQUECONTROL_TYPE)`: 0..=2, recorded (the simulation is direct
/// torque).
#[unsafe(no_mangle)]
pub extern "C" fn SetTorqueControlType(t: c_int) -> c_int {
    int_setter("SetTorqueControlType", t, (0..=2).contains(&t), |b| {
        b.firmware.torque_control_type = t
    })
}

/// `int SetGravityType(GRAVITY_TYPE)`: 0 or 1, recorded (the compensation is exact either way).
#[unsafe(no_mangle)]
pub extern "C" fn SetGravityType(t: c_int) -> c_int {
    int_setter("SetGravityType", t, (0..=1).contains(&t), |b| {
        b.firmware.gravity_type = t
    })
}

/// `int SetTorqueInactivityTimeMainController(int ms)`: the torque-inactivity fallback [ms] (> 0).
#[unsafe(no_mangle)]
pub extern "C" fn SetTorqueInactivityTimeMainController(ms: c_int) -> c_int {
    int_setter("SetTorqueInactivityTimeMainController", ms, ms > 0, |b| {
        b.firmware.inactivity_ms = ms as u64
    })
}

/// `int SetTorqueInactivityType(int)`: what the inactivity fallback does: 0 back to position
/// mode, 1 (the Jaco 2's documented default) the torque command set to zero, still in torque
/// mode; else 2100.
#[unsafe(no_mangle)]
pub extern "C" fn SetTorqueInactivityType(t: c_int) -> c_int {
    int_setter("SetTorqueInactivityType", t, (0..=1).contains(&t), |b| {
        b.firmware.inactivity_type = t
    })
}

/// `int SetTorqueSafetyFactor(float)`: finite and > 0, recorded.
#[unsafe(no_mangle)]
pub extern "C" fn SetTorqueSafetyFactor(f: c_float) -> c_int {
    call_base("SetTorqueSafetyFactor", |b, args| {
        args.arg = Some(f64::from(f));
        if !(f.is_finite() && f > 0.0) {
            return ERROR_INVALID_PARAM;
        }
        b.firmware.safety_factor = f;
        NO_ERROR_KINOVA
    })
}

/// Reads the first `joints` floats of a `float[70]` argument (logged).
///
/// # Safety
/// `p` non-null and readable for `n` ≤ 70 floats.
unsafe fn read_array(p: *const c_float, n: usize, args: &mut Args) -> [f32; MAX_ACTUATORS] {
    let mut v = [0.0; MAX_ACTUATORS];
    // SAFETY: the caller's contract (a float[COMMAND_SIZE]; only the first n ≤ 7 are read).
    let s = unsafe { std::slice::from_raw_parts(p, n.min(COMMAND_SIZE)) };
    v[..n].copy_from_slice(s);
    args.values = Some(s.to_vec());
    v
}

/// A `float[70]` call; `controlled`: refused with 1010 (the values still logged) outside
/// `StartControlAPI` … `StopControlAPI`.
fn array_call(
    name: &'static str,
    p: *mut c_float,
    controlled: bool,
    f: impl FnOnce(&mut Base, &[f32]) -> c_int,
) -> c_int {
    call(name, |api, args| {
        let started = api.control_started;
        let Some(b) = &mut api.base else {
            return ERROR_NO_DEVICE_FOUND;
        };
        if p.is_null() {
            return ERROR_INVALID_PARAM;
        }
        let n = b.joints();
        // SAFETY: non-null; the exported array calls' callers pass a float[COMMAND_SIZE].
        let v = unsafe { read_array(p, n, args) };
        if controlled && !started {
            return ERROR_NOT_INITIALIZED;
        }
        f(b, &v[..n])
    })
}

/// `int SendAngularTorqueCommand(float Command[70])`: joint torques [N·m] in the first `joints`
/// entries, clamped by `SetTorqueCommandMax`; acts over the period after the one it arrived in.
/// Ignored in position mode. A non-finite entry: 2100, not applied. Outside `StartControlAPI` …
/// `StopControlAPI`: 1010 (ERROR_NOT_INITIALIZED), not applied.
///
/// # Safety
/// `command` must be null or point to 70 readable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn SendAngularTorqueCommand(command: *mut c_float) -> c_int {
    array_call("SendAngularTorqueCommand", command, true, |b, v| {
        if v.iter().any(|x| !x.is_finite()) {
            return ERROR_INVALID_PARAM;
        }
        b.command(v);
        NO_ERROR_KINOVA
    })
}

fn positive_limits(v: &[f32]) -> Option<[f64; MAX_ACTUATORS]> {
    let mut out = [f64::INFINITY; MAX_ACTUATORS];
    for (o, x) in out.iter_mut().zip(v) {
        if !(x.is_finite() && *x > 0.0) {
            return None;
        }
        *o = f64::from(*x);
    }
    Some(out)
}

/// `int SetTorqueCommandMax(float[70])` [N·m]: torque commands are clamped to ± these (finite,
/// > 0; else 2100).
///
/// # Safety
/// `max` must be null or point to 70 readable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn SetTorqueCommandMax(max: *mut c_float) -> c_int {
    array_call(
        "SetTorqueCommandMax",
        max,
        false,
        |b, v| match positive_limits(v) {
            Some(l) => {
                b.firmware.torque_max = l;
                NO_ERROR_KINOVA
            }
            None => ERROR_INVALID_PARAM,
        },
    )
}

/// `int SetActuatorMaxVelocity(float[70])` [°/s]: a joint faster than this in torque mode makes
/// the base leave torque mode by itself (finite, > 0; else 2100).
///
/// # Safety
/// `max` must be null or point to 70 readable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn SetActuatorMaxVelocity(max: *mut c_float) -> c_int {
    array_call(
        "SetActuatorMaxVelocity",
        max,
        false,
        |b, v| match positive_limits(v) {
            Some(l) => {
                b.firmware.max_velocity_deg = l;
                NO_ERROR_KINOVA
            }
            None => ERROR_INVALID_PARAM,
        },
    )
}

/// `int GetAPIVersion(int version[3])`: [`API_VERSION`].
///
/// # Safety
/// `version` must be null or point to 3 writable ints.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetAPIVersion(version: *mut c_int) -> c_int {
    call("GetAPIVersion", |_, _| {
        if version.is_null() {
            return ERROR_INVALID_PARAM;
        }
        // SAFETY: non-null, 3 writable ints (contract above).
        unsafe { version.cast::<[c_int; 3]>().write_unaligned(API_VERSION) };
        NO_ERROR_KINOVA
    })
}

/// `int GetSystemErrorCount(unsigned *)`: the mode changes the firmware made by itself
/// (inactivity, max velocity, device gone).
///
/// # Safety
/// `count` must be null or point to a writable `unsigned int`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn GetSystemErrorCount(count: *mut c_uint) -> c_int {
    call_base("GetSystemErrorCount", |b, args| {
        if count.is_null() {
            return ERROR_INVALID_PARAM;
        }
        args.arg = Some(f64::from(b.events()));
        // SAFETY: non-null and writable (contract above).
        unsafe { count.write(b.events()) };
        NO_ERROR_KINOVA
    })
}

/// `int ArmlearnStandInStep(int periods)` (the stand-in's own): with `clock = "stepped"`
/// advances `periods` ≥ 0 base-loop periods and returns 1; with the wall clock (or a negative
/// count) 2100. Not affected by the device disappearing (time goes on).
#[unsafe(no_mangle)]
pub extern "C" fn ArmlearnStandInStep(periods: c_int) -> c_int {
    guard(kinova_api::STANDIN_STEP_SYMBOL, || {
        let mut g = lock();
        let mut args = Args {
            arg: Some(f64::from(periods)),
            ..Args::default()
        };
        let ret = match &mut g.api {
            None => ERROR_API_NOT_INITIALIZED,
            Some(api) if api.fault => UNKNOWN_ERROR,
            Some(api) => match api.fail_code(kinova_api::STANDIN_STEP_SYMBOL) {
                Some(code) => code,
                None if api.settings.clock != Clock::Stepped || periods < 0 => ERROR_INVALID_PARAM,
                None => {
                    let mut ret = NO_ERROR_KINOVA;
                    for _ in 0..periods {
                        if let Err(e) = api.tick() {
                            eprintln!("kinova-standin: the base loop: {e}");
                            ret = UNKNOWN_ERROR;
                            break;
                        }
                    }
                    ret
                }
            },
        };
        args.values = None;
        g.log_call(kinova_api::STANDIN_STEP_SYMBOL, ret, &args);
        ret
    })
}

// Every export against the ABI's alias: the bridge and the stand-in cannot disagree.
const _: kinova_api::VoidFn = InitAPI;
const _: kinova_api::VoidFn = CloseAPI;
const _: kinova_api::VoidFn = RefresDevicesList;
const _: kinova_api::GetDevicesFn = GetDevices;
const _: kinova_api::SetActiveDeviceFn = SetActiveDevice;
const _: kinova_api::VoidFn = StartControlAPI;
const _: kinova_api::VoidFn = StopControlAPI;
const _: kinova_api::VoidFn = SetAngularControl;
const _: kinova_api::GetAngularFn = GetAngularPosition;
const _: kinova_api::GetAngularFn = GetAngularVelocity;
const _: kinova_api::GetAngularFn = GetAngularForce;
const _: kinova_api::GetAngularFn = GetAngularForceGravityFree;
const _: kinova_api::GetAngularFn = GetAngularCommand;
const _: kinova_api::IntArgFn = SwitchTrajectoryTorque;
const _: kinova_api::GetIntFn = GetTrajectoryTorqueMode;
const _: kinova_api::IntArgFn = SetTorqueControlType;
const _: kinova_api::FloatArrayFn = SendAngularTorqueCommand;
const _: kinova_api::FloatArgFn = SetTorqueSafetyFactor;
const _: kinova_api::IntArgFn = SetGravityType;
const _: kinova_api::FloatArrayFn = SetTorqueCommandMax;
const _: kinova_api::FloatArrayFn = SetActuatorMaxVelocity;
const _: kinova_api::IntArgFn = SetTorqueInactivityType;
const _: kinova_api::IntArgFn = SetTorqueInactivityTimeMainController;
const _: kinova_api::GetApiVersionFn = GetAPIVersion;
const _: kinova_api::GetUintFn = GetSystemErrorCount;
const _: kinova_api::StandInStepFn = ArmlearnStandInStep;

/// Tests: the simulated base, read under the lock.
#[cfg(test)]
fn with_base<R>(f: impl FnOnce(&Base) -> R) -> Option<R> {
    lock().api.as_ref().and_then(|a| a.base.as_ref()).map(f)
}

#[cfg(test)]
mod tests;
