//! `lqr_hover` refuses to run outside a flight with one line naming what is missing, and refuses
//! arguments it does not take. (Its flights are tested in `tools/tests/external.rs`, where the
//! `kestrel` supervisor is built too; this test also makes `cargo test` build the binary those
//! tests start.)

use std::process::Command;

#[test]
fn without_the_protocol_flags_it_says_what_is_missing() {
    let output = Command::new(env!("CARGO_BIN_EXE_lqr_hover")).output().expect("lqr_hover runs");
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.starts_with("lqr_hover: ") && stderr.contains("--run-id"), "{stderr}");
}
