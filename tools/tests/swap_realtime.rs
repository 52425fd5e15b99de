//! A scheduled swap in `realtime` (ARCHITECTURE 6): the shadow takes over at the named tick and
//! the swap itself causes no runtime miss. Its own test binary, so that no other flight shares
//! the real-time core while it runs (cargo runs test binaries one after another).

use std::process::Command;

use serde_json::Value;

#[test]
fn a_realtime_swap_records_no_runtime_miss_at_the_swap() {
    let dir = std::env::temp_dir().join(format!("kestrel-swap-rt-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let output = Command::new(env!("CARGO_BIN_EXE_kestrel"))
        .args(["fly", "--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", "realtime"])
        .args(["--duration", "3", "--swap-at", "1.5s:smc", "--run-dir"])
        .arg(&dir)
        .output()
        .expect("kestrel runs");
    assert!(output.status.success(), "fly failed: {}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let run_id = stdout.lines().next().and_then(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).expect("run id");
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(run_id).join("report.json")).expect("report")).expect("json");
    let swap = &report["plant"]["swaps"][0];
    assert_eq!(swap["outcome"], "swapped", "{report}");
    let switch_tick = swap["tick"].as_u64().expect("tick");
    assert_eq!(switch_tick, 1500);
    // The misses the monitor saw, with the plant's own platform/runtime split in the report; a
    // miss at the switch tick or the next is the swap's.
    let misses: Vec<u64> = report["monitor"]["miss_ticks"].as_array().unwrap().iter().map(|t| t.as_u64().unwrap()).collect();
    let runtime_misses = report["plant"]["runtime_misses"].as_u64().unwrap();
    let at_swap: Vec<u64> = misses.iter().copied().filter(|t| (switch_tick..=switch_tick + 1).contains(t)).collect();
    assert!(at_swap.is_empty() || runtime_misses == 0, "runtime miss at the swap: {at_swap:?} ({runtime_misses} runtime misses)");
    println!("misses {:?}, runtime {runtime_misses}, max command difference {}", misses, swap["max_command_difference"]);
    let _ = std::fs::remove_dir_all(&dir);
}
