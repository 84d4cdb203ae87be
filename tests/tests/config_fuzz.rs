//! Reliability scenario 8 (the file decoders): mutated and random TOML fed to the learner's and
//! controller-rt's configuration parsers, and mutated sim-plant models (its TOML chain models and
//! URDF) to the model loader: an error naming the place, or a value, never a panic.
//! (The learner's JSON and dataset readers are fuzzed in learner/tests/decoders_never_panic.rs,
//! the payload decoders in shared-types/tests.)

use controller_rt::config::Settings;
use learner::config::{ConfigError, RunConfig};
use proptest::prelude::*;
use sim_plant::loader::{chain_from_toml, parse_urdf};
use sim_plant::plant::{ChainPlant, ChainPlantSettings};

const CONTROLLER_CONFIGS: [&str; 3] = [
    include_str!("../../config/pointmass.toml"),
    include_str!("../../config/arm2d.toml"),
    include_str!("../../config/jaco2.toml"),
];
const LEARN_CONFIGS: [&str; 3] = [
    include_str!("../../config/learn_pointmass.toml"),
    include_str!("../../config/learn_arm2d.toml"),
    include_str!("../../config/learn_jaco2.toml"),
];
const MODELS: [&str; 2] = [
    include_str!("../../robot-model/models/jaco2_j2n6s300.toml"),
    include_str!("../../robot-model/models/jaco2_j2s7s300.toml"),
];
const URDF: &str = r#"<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <link name="upper">
    <inertial><origin xyz="0 0 0.5"/><mass value="1.0"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="fore">
    <inertial><origin xyz="0 0 0.4"/><mass value="0.8"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.005"/></inertial>
  </link>
  <link name="end_effector"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="50" velocity="3"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0 0 1.0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="30" velocity="3"/></joint>
  <joint name="tip" type="fixed"><parent link="fore"/><child link="end_effector"/>
    <origin xyz="0 0 0.8"/></joint>
</robot>
"#;

/// A text edit: delete a line, cut a line short (plus junk), replace a value, insert a line of
/// junk, or truncate the text at a line.
fn mutate(base: &str, line: usize, op: u8, junk: &str) -> String {
    let mut lines: Vec<String> = base.lines().map(String::from).collect();
    let i = line % lines.len();
    match op {
        0 => {
            lines.remove(i);
        }
        1 => {
            let l = &lines[i];
            let cut = (line / 7) % (l.len() + 1);
            lines[i] = format!("{}{junk}", l.get(..cut).unwrap_or(l));
        }
        2 => {
            if let Some((k, _)) = lines[i].clone().split_once('=') {
                lines[i] = format!("{k}= {junk}");
            }
        }
        3 => lines.insert(i, junk.to_string()),
        _ => lines.truncate(i),
    }
    lines.join("\n")
}

fn junk() -> impl Strategy<Value = String> {
    prop_oneof![
        "[ -~]{0,12}",
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("1e400".to_string()),
        Just("-1".to_string()),
        Just("0".to_string()),
        Just("[]".to_string()),
        Just("\"x\"".to_string()),
    ]
}

fn check_learner_error(text: &str, e: &ConfigError) -> Result<(), TestCaseError> {
    let lines = text.lines().count() + 1;
    match e {
        ConfigError::Parse { line, message, .. } => {
            prop_assert!(*line <= lines, "line {} of {}: {}", line, lines, e);
            prop_assert!(!message.is_empty());
        }
        ConfigError::Invalid { line, field, .. } => {
            prop_assert!(*line <= lines, "line {} of {}: {}", line, lines, e);
            prop_assert!(!field.is_empty(), "{}", e);
        }
        ConfigError::Read { .. } => prop_assert!(false, "no file was read: {}", e),
    }
    prop_assert!(e.to_string().starts_with("c.toml:"), "{}", e);
    Ok(())
}

/// What a run builds from an accepted configuration before it talks to anyone: per condition the
/// initial state, the initial controller and the cost. A configuration that passes the loader
/// and fails here would fail at run time naming no field.
fn learner_builds_what_it_loaded(cfg: &RunConfig) -> Result<(), TestCaseError> {
    for c in 0..cfg.conditions.len() {
        let x0 = learner::run::initial_state(cfg, c);
        prop_assert!(x0.is_ok(), "initial state: {:?}", x0.err());
        let x0 = x0.unwrap();
        let k = learner::gps::initial_controller(cfg, &x0);
        prop_assert!(k.is_ok(), "initial controller: {:?}", k.err());
        let cost = learner::run::build_cost(cfg, c, None);
        prop_assert!(cost.is_ok(), "cost: {:?}", cost.err());
    }
    Ok(())
}

#[test]
fn the_unmutated_inputs_load() {
    for c in LEARN_CONFIGS {
        learner_builds_what_it_loaded(&RunConfig::parse(c, "c.toml").unwrap()).unwrap();
    }
    for c in CONTROLLER_CONFIGS {
        let s = Settings::from_toml_str(c, "c.toml").unwrap();
        shared_types::rt_setup::check(&controller_rt::realtime::request(&s.realtime)).unwrap();
    }
    for c in LEARN_CONFIGS {
        RunConfig::parse(c, "c.toml").unwrap();
    }
    for c in CONTROLLER_CONFIGS {
        Settings::from_toml_str(c, "c.toml").unwrap();
    }
    for m in MODELS {
        chain_from_toml(m, "m.toml").unwrap();
    }
    parse_urdf(URDF, "r.urdf", [0.0, 0.0, -9.81])
        .unwrap()
        .build(None)
        .unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn a_mutated_run_configuration_is_accepted_or_refused_with_its_place(
        which in 0usize..3, line in any::<usize>(), op in 0u8..5, junk in junk(),
    ) {
        let text = mutate(LEARN_CONFIGS[which], line, op, &junk);
        match RunConfig::parse(&text, "c.toml") {
            Err(e) => check_learner_error(&text, &e)?,
            Ok(cfg) => learner_builds_what_it_loaded(&cfg)?,
        }
    }

    #[test]
    fn random_text_as_a_run_configuration_is_refused_with_its_place(
        bytes in proptest::collection::vec(any::<u8>(), 0..512),
    ) {
        let text = String::from_utf8_lossy(&bytes);
        let e = RunConfig::parse(&text, "c.toml").unwrap_err();
        check_learner_error(&text, &e)?;
    }

    #[test]
    fn a_mutated_controller_configuration_is_accepted_or_refused_with_its_place(
        which in 0usize..3, line in any::<usize>(), op in 0u8..5, junk in junk(),
    ) {
        let text = mutate(CONTROLLER_CONFIGS[which], line, op, &junk);
        match Settings::from_toml_str(&text, "c.toml") {
            Err(e) => {
                prop_assert!(e.line <= text.lines().count() + 1, "{}", e);
                prop_assert!(e.to_string().starts_with("c.toml"), "{}", e);
                prop_assert!(!e.field.starts_with('#'), "{}", e);
            }
            // The real-time set-up it asks for, validated against this machine without applying
            // it (CI runs as root: applying would pin and re-schedule the test process).
            Ok(s) => {
                let req = controller_rt::realtime::request(&s.realtime);
                prop_assert!(
                    shared_types::rt_setup::check(&req).is_ok(),
                    "an accepted configuration's real-time request fails: {:?}",
                    req
                );
            }
        }
    }

    #[test]
    fn random_text_as_a_controller_configuration_is_refused(
        bytes in proptest::collection::vec(any::<u8>(), 0..512),
    ) {
        let text = String::from_utf8_lossy(&bytes);
        let e = Settings::from_toml_str(&text, "c.toml").unwrap_err();
        prop_assert!(e.to_string().starts_with("c.toml"), "{}", e);
    }

    #[test]
    fn a_mutated_model_file_loads_or_is_refused_naming_the_file(
        which in 0usize..2, line in any::<usize>(), op in 0u8..5, junk in junk(),
    ) {
        let text = mutate(MODELS[which], line, op, &junk);
        match chain_from_toml(&text, "m.toml") {
            Ok(model) => {
                let _ = ChainPlant::new("m", model, ChainPlantSettings::default());
            }
            Err(e) => prop_assert!(e.to_string().contains("m.toml"), "{}", e),
        }
    }

    #[test]
    fn a_mutated_urdf_loads_or_is_refused_naming_the_file(
        pos in any::<usize>(), len in 0usize..24, junk in "[ -~]{0,8}",
    ) {
        // Replace a span of characters (the URDF is ASCII) with junk.
        let start = pos % URDF.len();
        let end = (start + len).min(URDF.len());
        let text = format!("{}{junk}{}", &URDF[..start], &URDF[end..]);
        match parse_urdf(&text, "r.urdf", [0.0, 0.0, -9.81]) {
            Ok(desc) => {
                if let Ok(model) = desc.build(None) {
                    let _ = ChainPlant::new("r", model, ChainPlantSettings::default());
                }
            }
            Err(e) => prop_assert!(e.to_string().contains("r.urdf"), "{}", e),
        }
    }
}
