//! A controller of one's own (`examples/external_pd`, which links only `kestrel-runtime` and
//! `kestrel-controller`): flown as the active controller in lockstep it gives the truth digest
//! of the built-in PD law, bit for bit; and `kestrel swap --exec` swaps it into a realtime
//! flight, where it takes over and the flight goes on. A law of one's own
//! (`examples/lqr_hover`, LQR with an integrator, Kestrel's pipeline around it) flies, repeats
//! its digest, stands by and takes over, and swaps into a flight and back out.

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

#[test]
fn a_law_of_ones_own_flies_repeats_its_digest_and_takes_over_as_the_standby() {
    let dir = temp_dir("external-lqr");
    let lqr = sibling("lqr_hover");
    let lqr = lqr.to_str().expect("utf-8");
    let flags = ["--mode", "lockstep", "--seed", "1", "--duration", "10"];
    let digests = |report: &kestrel::flight::FlightReport| {
        let plant = report.plant.as_ref().expect("the plant reported");
        (plant.ticks, plant.truth_digest.clone(), plant.command_digest.clone())
    };
    let first = common::fly(&[&flags[..], &["--controller-exec", lqr]].concat(), &dir);
    let again = common::fly(&[&flags[..], &["--controller-exec", lqr]].concat(), &dir);
    let pd = common::fly(&[&flags[..], &["--controller", "pd"]].concat(), &dir);
    assert_eq!(digests(&first).0, 10_000, "flown to its end");
    assert_eq!(digests(&first), digests(&again), "the same flight, bit for bit");
    assert_ne!(digests(&first).1, digests(&pd).1, "another law than PD flew");
    assert!(first.deaths.is_empty(), "{:?}", first.deaths);
    // As the standby: the active DSMNDOBC killed at 2 s, the law takes over at that tick, the
    // same way on every run (its integrator rebuilt from the applied thrusts while it stood by).
    let standby = || {
        let report = common::fly(&[&flags[..], &["--standby-exec", lqr, "--fault", "2s:kill:controller"]].concat(), &dir);
        let failover = report.events.iter().find(|e| e.kind == EventKind::Failover).expect("a failover").clone();
        assert_eq!((failover.tick, failover.generation), (2000, 2), "{failover:?}");
        assert_eq!(report.active_generation, 2);
        digests(&report)
    };
    let (one, two) = (standby(), standby());
    assert_eq!(one.0, 10_000, "flown to its end on the standby");
    assert_eq!(one, two, "the failover to a law of one's own is the same on every run");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A law's own gains are its table of the flight's configuration, `[controller.laws.NAME]`:
/// another weight flies another flight; a bad value or a misspelt key is refused by the law's
/// program as it starts, naming it, and nothing flies.
#[test]
fn a_law_of_ones_own_takes_its_gains_from_its_table_and_refuses_a_bad_one() {
    let dir = temp_dir("external-lqr-gains");
    let lqr = sibling("lqr_hover");
    let fly_with = |table: &str| {
        let config = dir.join(format!("config-{}.toml", table.len()));
        std::fs::write(&config, format!("[controller.laws.lqr_hover]\n{table}\n")).expect("written");
        let args = ["fly", "--mode", "lockstep", "--seed", "1", "--duration", "2", "--controller-exec"];
        let output = common::kestrel(
            &[&args[..], &[lqr.to_str().unwrap(), "--config", config.to_str().unwrap(), "--run-dir", dir.to_str().unwrap()]].concat(),
        );
        (output.status.code(), format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr)))
    };
    let digest = |said: &str| said.lines().find(|l| l.starts_with("truth digest:")).map(str::to_string);
    let (code, default) = fly_with("");
    assert_eq!(code, Some(0), "{default}");
    let (code, tighter) = fly_with("z_error = 0.05");
    assert_eq!(code, Some(0), "{tighter}");
    assert!(digest(&default).is_some() && digest(&default) != digest(&tighter), "another weight, another flight: {default}{tighter}");
    for (table, says) in [("z_error = -1.0", "[controller.laws.lqr_hover]: z_error = -1"), ("z_eror = 0.1", "unknown field `z_eror`")] {
        let (code, said) = fly_with(table);
        assert_eq!(code, Some(1), "{said}");
        assert!(said.contains(says) && said.contains("before it was ready") && digest(&said).is_none(), "{said}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_law_of_ones_own_is_swapped_into_a_realtime_flight_and_back_out() {
    let dir = temp_dir("external-lqr-swap");
    let mut flight = common::start(&["--mode", "realtime", "--duration", "6", "--priority", "none"], &dir, Stdio::null());
    flight.wait_for_plant();
    std::thread::sleep(Duration::from_millis(500));
    let lqr = sibling("lqr_hover");
    let into = flight.swap(&["--exec", lqr.to_str().unwrap()]);
    let back = flight.swap(&["--to", "dsmndobc"]);
    let (status, report) = flight.finish();
    for (what, output) in [("into", &into), ("back", &back)] {
        assert!(
            output.status.success(),
            "swapped {what}: {} {}",
            String::from_utf8_lossy(&output.stdout),
            String::from_utf8_lossy(&output.stderr)
        );
    }
    assert!(status.success(), "{report:?}");
    let swaps: Vec<_> = report.events.iter().filter(|e| e.kind == EventKind::Swap).map(|e| (e.previous_generation, e.generation)).collect();
    assert_eq!(swaps, [(Some(1), 2), (Some(2), 3)], "into the law of one's own, then back to DSMNDOBC");
    assert_eq!(report.active_generation, 3);
    let lqr_record = report.controllers.iter().find(|c| c.generation == 2).expect("generation 2");
    assert!(lqr_record.program.ends_with("lqr_hover"), "{lqr_record:?}");
    assert!(report.deaths.is_empty(), "every controller ended cleanly: {:?}", report.deaths);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A plant of one's own (`examples/external_plant`: Kestrel's simulator behind the runtime's
/// plant trait, run as its own program) flies the built-in plant's flight bit for bit. Its
/// record names the plant and holds every tick whole; `kestrel replay` replays it on the
/// controller side (the observer and the law on the logged sensors, bit-exact, and a sensor
/// changed in the record is found at its tick), and `--simulate` re-runs Kestrel's simulator in
/// its place to the same truth digest.
#[test]
fn a_plant_of_ones_own_flies_the_builtin_digest_and_replays_bit_exact() {
    let dir = temp_dir("external-plant");
    let external = sibling("external_plant");
    let flags = ["--mode", "lockstep", "--seed", "1", "--duration", "10"];
    let own = common::fly(&[&flags[..], &["--plant-exec", external.to_str().unwrap()]].concat(), &dir);
    let builtin = common::fly(&flags, &dir);
    let (own_plant, builtin_plant) = (own.plant.as_ref().expect("the plant reported"), builtin.plant.as_ref().expect("plant"));
    assert_eq!(own_plant.ticks, 10_000);
    assert_eq!(own_plant.truth_digest, builtin_plant.truth_digest, "external_plant = Kestrel's plant, bit for bit");
    assert_eq!(own_plant.command_digest, builtin_plant.command_digest);
    assert!(own.deaths.is_empty(), "{:?}", own.deaths);
    let run = dir.join(&own.run_id);
    let replay = |extra: &[&str]| {
        let output = common::kestrel(&[&["replay", run.to_str().expect("utf-8")][..], extra].concat());
        let said = format!("{}{}", String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
        assert!(output.status.success(), "kestrel replay {extra:?}: {said}");
        said
    };
    let said = replay(&[]);
    assert!(said.contains("bit-exact on the controller side: 10000 estimates and 10000 commands"), "{said}");
    let said = replay(&["--simulate"]);
    assert!(said.contains(&format!("bit-exact: truth digest {}", own_plant.truth_digest)), "{said}");
    // The check can fail: one logged sensor value one bit off, and the replay names its tick.
    let flight = kestrel::replay::Flight::load(&run).expect("the run loads");
    assert_eq!(flight.info.plant.as_deref(), Some(format!("exec {}", external.display()).as_str()), "the log names the plant");
    assert!(!flight.log.facts.holds_digests(), "a plant that cannot be re-run: every tick whole");
    let pattern = flight.pattern().expect("a pattern");
    let mut log = graph::flight_log::read(&flight.log.path).expect("the log reads whole");
    let sensors = log.sensors.iter_mut().find(|s| s.header.tick == 5000).expect("sensors[5000]");
    sensors.measured.z = f64::from_bits(sensors.measured.z.to_bits() ^ 1);
    let mut ticks = graph::replay::RecordTicks::new(&log);
    let side = graph::replay::controller_side(&flight.config, &pattern, &mut ticks).expect("replays");
    let (tick, how) = side.first_difference.expect("a difference");
    assert_eq!(tick, 5000, "{how}");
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
