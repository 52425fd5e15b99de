//! `kestrel sweep --shard I/N` and `--merge`: a sweep split into parts, each run on its own (as
//! a job array would), joins into the tables and JSON of the sweep run whole, byte for byte,
//! every run's truth digest included; parts that do not make one sweep are refused by name.

mod common;

use std::path::Path;

fn kestrel(args: &[&str]) -> (Option<i32>, String, String) {
    let output = common::kestrel(args);
    (output.status.code(), String::from_utf8_lossy(&output.stdout).into_owned(), String::from_utf8_lossy(&output.stderr).into_owned())
}

fn path(p: &Path) -> &str {
    p.to_str().expect("utf-8")
}

#[test]
fn a_sharded_sweep_merges_into_the_whole_sweep_bit_for_bit() {
    let dir = common::temp_dir("sweep-shard");
    // Short runs, one of them diverging (W20 = 100 m/s): the exit status travels too.
    let sweep = ["sweep", "--wind", "20:100:80", "--seeds", "2", "--duration", "2", "--controller", "dsmndobc,pd"];
    let whole = dir.join("whole.json");
    let (whole_code, whole_out, whole_err) = kestrel(&[&sweep[..], &["--json", path(&whole)]].concat());
    assert!(matches!(whole_code, Some(0) | Some(3)), "{whole_err}");
    let parts: Vec<_> = (1..=3).map(|i| dir.join(format!("part-{i}.json"))).collect();
    // The parts run in any order, each with its own thread count.
    for (i, part) in [(3, &parts[2]), (1, &parts[0]), (2, &parts[1])] {
        let shard = format!("{i}/3");
        let (code, out, err) = kestrel(&[&sweep[..], &["--shard", &shard, "--threads", "1", "--json", path(part)]].concat());
        assert!(matches!(code, Some(0) | Some(3)), "shard {shard}: {err}");
        assert!(out.contains(&format!("shard {shard}")), "{out}");
    }
    let merged = dir.join("merged.json");
    let (code, out, err) = kestrel(&["sweep", "--merge", path(&parts[1]), path(&parts[0]), path(&parts[2]), "--json", path(&merged)]);
    assert_eq!(code, whole_code, "{err}");
    assert_eq!(out, whole_out, "the merged tables are the whole sweep's");
    let (a, b) = (std::fs::read_to_string(&whole).expect("whole"), std::fs::read_to_string(&merged).expect("merged"));
    assert_eq!(a, b, "the merged JSON is the whole sweep's");
    let json: serde_json::Value = serde_json::from_str(&a).expect("JSON");
    assert_eq!(json["runs"].as_array().map(Vec::len), Some(2 * 2 * 2), "a run per speed, controller and seed: {a}");
    assert!(json["runs"][0]["truth_digest"].as_str().is_some_and(|d| d.len() == 16), "{a}");

    // Parts that are not one sweep.
    let (code, _, err) = kestrel(&["sweep", "--merge", path(&parts[0]), path(&parts[1])]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("shard 3/3 is missing"), "{err}");
    let (code, _, err) = kestrel(&["sweep", "--merge", path(&parts[0]), path(&parts[0]), path(&parts[2])]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("are both shard 1/3"), "{err}");
    let other = dir.join("other.json");
    let (code, _, err) = kestrel(&["sweep", "--wind", "30", "--seeds", "1", "--duration", "1", "--shard", "1/3", "--json", path(&other)]);
    assert_eq!(code, Some(0), "{err}");
    let (code, _, err) = kestrel(&["sweep", "--merge", path(&other), path(&parts[1]), path(&parts[2])]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("is a part of another sweep"), "{err}");
    let (code, _, err) = kestrel(&["sweep", "--merge", path(&whole)]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("not a part of `kestrel sweep --shard`"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_shard_needs_a_file_and_a_number_it_can_be() {
    for (args, expected) in [
        (vec!["sweep", "--shard", "1/3"], "--json"),
        (vec!["sweep", "--shard", "0/3", "--json", "x.json"], "expected I/N"),
        (vec!["sweep", "--shard", "4/3", "--json", "x.json"], "expected I/N"),
        (vec!["sweep", "--merge", "a.json", "--wind", "30"], "--wind"),
    ] {
        let (code, _, err) = kestrel(&args);
        assert_eq!(code, Some(2), "{args:?}: {err}");
        assert!(err.contains(expected) && err.lines().count() <= 2, "{args:?}: {err}");
    }
}
