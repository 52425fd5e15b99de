//! A controller of one's own (`examples/external_pd`, which links only `kestrel-runtime` and
//! `kestrel-controller`): flown as the active controller in lockstep it gives the truth digest
//! of the built-in PD law, bit for bit; and `kestrel swap --exec` swaps it into a realtime
//! flight, where it takes over and the flight goes on.

use std::process::Stdio;
use std::time::Duration;

use common::{sibling, temp_dir};
use kestrel::flight::EventKind;

mod common;

#[test]
fn an_external_pd_controller_flies_the_builtin_pd_digest_in_lockstep() {
    let dir = temp_dir("external-lockstep");
    let external = sibling("external_pd");
    let flags = ["--mode", "lockstep", "--seed", "1", "--duration", "10"];
    let own = common::fly(&[&flags[..], &["--controller-exec", external.to_str().unwrap()]].concat(), &dir);
    let builtin = common::fly(&[&flags[..], &["--controller", "pd"]].concat(), &dir);
    let (own_plant, builtin_plant) = (own.plant.as_ref().expect("plant"), builtin.plant.as_ref().expect("plant"));
    assert_eq!(own_plant.ticks, 10_000);
    assert_eq!(own_plant.truth_digest, builtin_plant.truth_digest, "external_pd = kestrel's PD, bit for bit");
    assert_eq!(own_plant.command_digest, builtin_plant.command_digest);
    assert!(own.controller.starts_with("exec ") && own.controller.ends_with("external_pd"), "{}", own.controller);
    assert!(own.controller_process.is_some(), "the external controller reported like a built-in one");
    println!("truth digest {}", own_plant.truth_digest);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_external_controller_is_swapped_into_a_realtime_flight() {
    let dir = temp_dir("external-swap");
    let mut flight = common::start(&["--mode", "realtime", "--duration", "5", "--controller", "pd"], &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(500));
    let external = sibling("external_pd");
    let output = flight.swap(&["--exec", external.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&output.stdout).to_string();
    let (status, report) = flight.finish();
    assert!(status.success(), "{report:?}");
    println!("{said}");
    assert!(output.status.success(), "swapped: {said} {}", String::from_utf8_lossy(&output.stderr));
    let swap = report.events.iter().find(|e| e.kind == EventKind::Swap).expect("a swap event");
    assert_eq!((swap.previous_generation, swap.generation), (Some(1), 2));
    assert_eq!(report.active_generation, 2);
    let external_record = report.controllers.iter().find(|c| c.generation == 2).expect("generation 2");
    assert!(external_record.program.ends_with("external_pd"), "{external_record:?}");
    assert!(report.deaths.is_empty(), "both controllers ended cleanly: {:?}", report.deaths);
    assert_eq!(report.plant.as_ref().expect("plant").ticks, 5000, "the flight flew to its end");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The binary people run is the one the suite leaves in target/release: `cargo test --workspace`
/// unifies the features of the whole build, so a feature that a dev-dependency turns on in a
/// workspace crate would be in the `kestrel` the suite leaves behind (it once wrote a test-only
/// field into every controller setup file, which an outside controller built apart refused).
/// No workspace crate may be asked for a feature by a dev-dependency.
#[test]
fn no_dev_dependency_turns_on_a_feature_of_a_workspace_crate() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the workspace root").to_path_buf();
    let read = |path: &std::path::Path| -> toml::Table { std::fs::read_to_string(path).expect("Cargo.toml").parse().expect("TOML") };
    let workspace = read(&root.join("Cargo.toml"));
    let members: Vec<String> =
        workspace["workspace"]["members"].as_array().expect("members").iter().map(|m| m.as_str().unwrap().to_string()).collect();
    let own: Vec<String> = workspace["workspace"]["dependencies"]
        .as_table()
        .expect("workspace dependencies")
        .iter()
        .filter(|(_, spec)| spec.get("path").is_some())
        .map(|(name, _)| name.clone())
        .collect();
    assert!(own.len() >= 8, "the workspace's own crates: {own:?}");
    let mut asked = Vec::new();
    for member in &members {
        let manifest = read(&root.join(member).join("Cargo.toml"));
        let Some(dev) = manifest.get("dev-dependencies").and_then(|d| d.as_table()) else { continue };
        for (name, spec) in dev {
            if own.contains(name) && spec.get("features").is_some() {
                asked.push(format!("{member}: {name} {spec}"));
            }
        }
    }
    assert!(asked.is_empty(), "dev-dependencies that would change the shipped binary after a test run: {asked:?}");
}
