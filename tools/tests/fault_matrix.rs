//! `kestrel bench --faults`: every cell of the fault matrix ends as the README documents, and
//! the table and faults.json say so (issue "Faults", point 12), each cell judged by its record
//! too: the digests, the lost samples, `kestrel replay`. One trial a cell, under the normal
//! scheduler (the suite's other flights share the machine).

use std::process::Command;

const KESTREL: &str = env!("CARGO_BIN_EXE_kestrel");

#[test]
fn every_fault_of_the_matrix_ends_as_documented() {
    let out = std::env::temp_dir().join(format!("kestrel-test-fault-matrix-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let output = Command::new(KESTREL)
        .args(["bench", "--faults", "--trials", "1", "--priority", "none", "--out"])
        .arg(&out)
        .output()
        .expect("kestrel bench runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    let matrix: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("faults.json")).expect("faults.json written")).expect("faults.json is JSON");
    let cells = matrix["cells"].as_array().expect("cells");
    assert_eq!(cells.len(), kestrel::bench::faults::MATRIX.len(), "every cell reported");
    for cell in cells {
        let trials = cell["trials"].as_array().expect("trials");
        assert_eq!(trials.len(), 1);
        for trial in trials {
            assert_eq!(trial["met"], true, "{}: {}", cell["fault"], trial["why_not"]);
            assert_eq!(trial["left_after_clean"], 0, "{}", cell["fault"]);
            assert_eq!(trial["record_readable"], true, "{}", cell["fault"]);
            // Judged by the record, not only a readable log: every run replays bit-exact as far
            // as its log goes, whole where the records are whole, to the hole where they are not.
            assert_eq!(trial["replay"]["exit"], "exit 0", "{}: {}", cell["fault"], trial["replay"]);
            let whole = ["completes", "fails_over", "completes_maybe_failing_over"].contains(&cell["expected"].as_str().unwrap_or(""));
            if whole {
                assert_eq!(trial["digests_equal"], true, "{}: the monitor's digests are the plant's", cell["fault"]);
                assert!(trial["replay"]["partial"].is_null(), "{}: {}", cell["fault"], trial["replay"]);
            }
            if cell["expected"] == "monitor_lost_samples" {
                assert!(trial["monitor_lost"].as_u64().is_some_and(|n| n > 0), "{}: {}", cell["fault"], trial["monitor_lost"]);
                assert!(trial["replay"]["partial"].is_string(), "{}: {}", cell["fault"], trial["replay"]);
            }
        }
    }
    assert_eq!(matrix["all_met"], true);
    assert_eq!(output.status.code(), Some(0), "{}", String::from_utf8_lossy(&output.stderr));
    // The table names every fault.
    for cell in kestrel::bench::faults::MATRIX {
        assert!(stdout.contains(&cell.name()), "{} in the table", cell.name());
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_trial_count_out_of_range_is_refused_before_anything_flies() {
    let out = std::env::temp_dir().join(format!("kestrel-test-fault-matrix-refused-{}", std::process::id()));
    let output = Command::new(KESTREL).args(["bench", "--faults", "--trials", "0", "--out"]).arg(&out).output().expect("runs");
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("--trials 0") && stderr.contains("1 to 100"), "{stderr}");
    assert!(!out.join("faults.json").exists());
    let output = Command::new(KESTREL).args(["bench", "--trials", "2"]).output().expect("runs");
    assert_eq!(output.status.code(), Some(2), "--trials without --faults");
}
