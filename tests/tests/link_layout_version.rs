//! A program built against another payload layout (another `LINK_LAYOUT_VERSION`, or a C bridge
//! built against another header) cannot connect: iceoryx2 refuses the service's type, and the
//! link's error names both type names, which end in the two layout versions.

use iceoryx2::prelude::*;
use shared_types::link::{Link, unique_prefix};
use shared_types::{PlantState, type_names};

/// A plant state of layout version 0, as an older bridge would register it.
#[derive(Debug, Clone, Copy)]
#[repr(C)]
struct OldPlantState {
    seq: u64,
}

// SAFETY: #[repr(C)], one integer.
unsafe impl ZeroCopySend for OldPlantState {
    unsafe fn type_name() -> &'static str {
        "armlearn::PlantState.v0"
    }
}

#[test]
fn a_payload_of_another_layout_version_is_refused_naming_both_type_names() {
    let prefix = unique_prefix("layout");
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name = format!("{prefix}/state");
    let sn: ServiceName = name.as_str().try_into().unwrap();
    let old = node
        .service_builder(&sn)
        .publish_subscribe::<OldPlantState>()
        .open_or_create()
        .unwrap();
    let link = Link::open(&prefix, "controller").unwrap();
    let e = link.subscriber::<PlantState>().unwrap_err().to_string();
    println!("{e}");
    assert!(
        e.contains(&format!("`{name}`"))
            && e.contains("`armlearn::PlantState.v0`")
            && e.contains(&format!("`{}`", type_names::PLANT_STATE)),
        "{e}"
    );
    assert!(type_names::PLANT_STATE.ends_with(&format!(".v{}", shared_types::LINK_LAYOUT_VERSION)));
    drop(old);
}
