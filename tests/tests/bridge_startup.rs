//! Issue 18, "Done when": `jaco-bridge check` and `jaco-bridge serve`, the binaries, exit 2 with
//! one line naming the cause and the vendor's code for the stand-in library in its "no device"
//! mode (1015, what the vendor's library returns on a machine without an arm), in its "comm layer
//! missing" mode (2002, the vendor's code when libusb or the comm layer cannot be loaded), and for
//! a folder with no library ("library not found").
//!
//! The stand-in is given as the vendor's is: a folder holding `USBCommandLayerUbuntu.so` (here a
//! symlink to `libkinova_standin.so`), found by `--sdk` or by `KINOVA_SDK_DIR`.

use std::path::{Path, PathBuf};
use std::process::Command;

use hil_tests::bridge::{STANDIN_LIBRARY, repo_root, standin_sdk};
use hil_tests::workspace_bin;

/// A folder laid out as the vendor's SDK, its command layer the stand-in; and the stand-in's
/// configuration file.
struct Sdk {
    dir: PathBuf,
}

impl Sdk {
    fn new(name: &str, standin_toml: &str, with_library: bool) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "armlearn_bridge_startup_{name}_{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("sdk")).unwrap();
        if with_library {
            let lib = standin_sdk()
                .unwrap_or_else(|e| panic!("{e}"))
                .join(STANDIN_LIBRARY);
            std::os::unix::fs::symlink(&lib, dir.join("sdk").join("USBCommandLayerUbuntu.so"))
                .unwrap();
        }
        std::fs::write(dir.join("standin.toml"), standin_toml).unwrap();
        Self { dir }
    }

    fn sdk(&self) -> String {
        self.dir.join("sdk").display().to_string()
    }

    fn profile(&self) -> String {
        repo_root()
            .join("config/jaco2_real.toml")
            .display()
            .to_string()
    }

    /// Runs `jaco-bridge ARGS` with the stand-in's configuration (and `KINOVA_SDK_DIR` when
    /// `sdk_env`); its exit code and stderr.
    fn run(&self, args: &[&str], sdk_env: bool) -> (Option<i32>, String) {
        let bin = workspace_bin("jaco-bridge").unwrap_or_else(|e| panic!("{e}"));
        let mut cmd = Command::new(bin);
        cmd.args(args)
            .env("KINOVA_STANDIN_CONFIG", self.dir.join("standin.toml"))
            .env_remove("KINOVA_SDK_DIR");
        if sdk_env {
            cmd.env("KINOVA_SDK_DIR", self.sdk());
        }
        let out = cmd.output().expect("running jaco-bridge");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    }
}

impl Drop for Sdk {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `check` (by `--sdk`) and `serve` (by `KINOVA_SDK_DIR`) both exit 2 with a line holding every
/// one of `words`.
fn both_refuse(sdk: &Sdk, words: &[&str]) {
    let profile = sdk.profile();
    let s = sdk.sdk();
    let check = ["check", "--sdk", &s, "--config", &profile];
    let serve = [
        "serve",
        "--config",
        &profile,
        "--token",
        "77",
        "--prefix",
        "bridge_startup_never",
        "--duration",
        "1",
    ];
    for (args, env) in [(&check[..], false), (&serve[..], true)] {
        let (code, err) = sdk.run(args, env);
        assert_eq!(code, Some(2), "jaco-bridge {args:?}: {err}");
        let line = err
            .lines()
            .find(|l| words.iter().all(|w| l.contains(w)))
            .unwrap_or_else(|| panic!("jaco-bridge {args:?}: no line naming {words:?}:\n{err}"));
        assert!(!err.contains("panicked"), "{err}");
        println!("{}: {line}", args[0]);
    }
}

#[test]
fn no_arm_is_init_api_1015_for_check_and_serve() {
    let sdk = Sdk::new("1015", "[faults]\nno_device = true\n", true);
    both_refuse(&sdk, &["InitAPI returned 1015", "ERROR_NO_DEVICE_FOUND"]);
}

#[test]
fn a_missing_comm_layer_is_init_api_2002_for_check_and_serve() {
    let sdk = Sdk::new("2002", "[faults]\ncomm_layer_missing = true\n", true);
    both_refuse(&sdk, &["InitAPI returned 2002", "ERROR_LOAD_COMM_DLL"]);
}

#[test]
fn a_folder_without_the_library_is_library_not_found_for_check_and_serve() {
    let sdk = Sdk::new("nolib", "", false);
    let expected = format!(
        "library not found: {}",
        Path::new(&sdk.sdk())
            .join("USBCommandLayerUbuntu.so")
            .display()
    );
    both_refuse(&sdk, &[&expected]);
}
