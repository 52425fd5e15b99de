//! Golden digests: the truth and command digests of a small fixed set of runs, pinned.
//!
//! Every other determinism test is relative (lockstep equals sim, a replay equals its flight),
//! so a change that moves both sides at once passes them. These do not: each digest is the
//! value Kestrel gave when it was pinned, on any machine (docs/model.md §6: one seed, portable
//! streams, a fixed order of evaluation). Changing one is a deliberate act: the new value goes
//! here with a line in CHANGELOG.md that says why the flight changed.

mod common;

use serde_json::Value;

/// One pinned run: the `kestrel sim` flags, the law, and its (truth, command) digests.
struct Golden {
    flags: &'static [&'static str],
    law: &'static str,
    truth: &'static str,
    command: &'static str,
}

/// `kestrel sim --scenario s1 --wind 20 --duration 30 --seed 1`, the paper's first scenario.
const S1: &[&str] = &["--scenario", "s1", "--wind", "20", "--duration", "30", "--seed", "1"];

const SIM: &[Golden] = &[
    Golden { flags: S1, law: "dsmndobc", truth: "f6752a75bcbf0e6e", command: "53ed26939df1ec80" },
    Golden { flags: S1, law: "pd", truth: "b0cf955f8af9a0f3", command: "de7fbf9ba2744926" },
    Golden { flags: S1, law: "smc", truth: "205099826e43984d", command: "9da950767e3f0ade" },
    Golden {
        flags: &["--scenario", "s3+", "--duration", "30", "--seed", "1"],
        law: "dsmndobc",
        truth: "2f51b1349e8f7e15",
        command: "8b0c9a98db9fdaf9",
    },
    Golden { flags: &["--scenario", "land", "--seed", "1"], law: "dsmndobc", truth: "34b580b637472c7b", command: "91ea1ada87b6a884" },
];

/// The lockstep flight: `kestrel fly --mode lockstep` with these flags, its plant's digests.
const LOCKSTEP_FLAGS: &[&str] = &["--mode", "lockstep", "--duration", "5", "--seed", "1", "--controller", "dsmndobc"];
const LOCKSTEP_TRUTH: &str = "bf4aad61d6fa8ba3";
const LOCKSTEP_COMMAND: &str = "1de12d25e3693634";

/// The (truth, command) digests of every run of `kestrel sim FLAGS --controller LAW --json`.
fn sim_digests(flags: &[&str], law: &str) -> Vec<(String, String)> {
    let dir = common::temp_dir("golden-sim");
    let json = dir.join("sim.json");
    let mut args = flags.to_vec();
    args.extend(["--controller", law, "--json", json.to_str().expect("utf-8")]);
    let mut command = vec!["sim"];
    command.extend(args);
    let output = common::kestrel(&command);
    assert!(output.status.success(), "kestrel {command:?}: {}", String::from_utf8_lossy(&output.stderr));
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json).expect("the JSON")).expect("JSON");
    let _ = std::fs::remove_dir_all(&dir);
    let mut digests = Vec::new();
    for scenario in report["scenarios"].as_array().expect("scenarios") {
        for controller in scenario["controllers"].as_array().expect("controllers") {
            for run in controller["runs"].as_array().expect("runs") {
                digests.push((
                    run["truth_digest"].as_str().expect("truth").to_string(),
                    run["command_digest"].as_str().expect("command").to_string(),
                ));
            }
        }
    }
    digests
}

#[test]
fn sim_digests_are_the_pinned_ones() {
    let mut wrong = Vec::new();
    for golden in SIM {
        let digests = sim_digests(golden.flags, golden.law);
        assert_eq!(digests.len(), 1, "{:?} {}: one run", golden.flags, golden.law);
        let (truth, command) = &digests[0];
        println!("{:?} {}: truth {truth}, command {command}", golden.flags, golden.law);
        if truth != golden.truth || command != golden.command {
            wrong.push(format!(
                "kestrel sim {} --controller {}: truth {truth} (pinned {}), command {command} (pinned {})",
                golden.flags.join(" "),
                golden.law,
                golden.truth,
                golden.command
            ));
        }
    }
    assert!(wrong.is_empty(), "digests changed (a deliberate change pins the new ones with a CHANGELOG line):\n{}", wrong.join("\n"));
}

#[test]
fn a_lockstep_flight_gives_the_pinned_digests() {
    let dir = common::temp_dir("golden-lockstep");
    let report = common::fly(LOCKSTEP_FLAGS, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let plant = report.plant.as_ref().expect("the plant reported");
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    println!("kestrel fly {}: truth {}, command {}", LOCKSTEP_FLAGS.join(" "), plant.truth_digest, plant.command_digest);
    assert_eq!(plant.ticks, 5000, "the flight flew to its end");
    assert_eq!(
        (monitor.truth_digest.as_str(), monitor.command_digest.as_str()),
        (plant.truth_digest.as_str(), plant.command_digest.as_str())
    );
    assert_eq!(
        (plant.truth_digest.as_str(), plant.command_digest.as_str()),
        (LOCKSTEP_TRUTH, LOCKSTEP_COMMAND),
        "kestrel fly {}: the digests changed (a deliberate change pins the new ones with a CHANGELOG line)",
        LOCKSTEP_FLAGS.join(" ")
    );
}
