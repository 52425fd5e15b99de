//! `kestrel sim --plot`: the paper's figure set with every controller asked for overlaid, or one
//! controller's figures alone; each a PNG.

mod common;

use common::{kestrel, temp_dir};

fn is_png(path: &std::path::Path) -> bool {
    std::fs::read(path).is_ok_and(|bytes| bytes.starts_with(b"\x89PNG\r\n\x1a\n") && bytes.len() > 10_000)
}

#[test]
fn sim_plots_the_three_controllers_overlaid_or_one_alone() {
    let dir = temp_dir("plots");
    let all = dir.join("all");
    let output = kestrel(&["sim", "--scenario", "s1", "--controller", "all", "--duration", "2", "--plot", all.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("plots of s1 seed 1 (DSMNDOBC, PD (ours), SMC (ours))"), "{stdout}");
    for file in ["tracking.png", "tracking-error.png", "disturbance.png", "estimate-error.png", "path3d.png"] {
        assert!(is_png(&all.join(file)), "{file} written as a PNG");
    }
    let one = dir.join("one");
    let output = kestrel(&["sim", "--scenario", "s1", "--controller", "pd", "--duration", "2", "--plot", one.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let mut written: Vec<String> =
        std::fs::read_dir(&one).expect("plots").map(|e| e.expect("entry").file_name().to_string_lossy().into_owned()).collect();
    written.sort();
    assert_eq!(written, ["disturbance.png", "path3d.png", "tracking-error.png", "tracking.png"]);
    let _ = std::fs::remove_dir_all(&dir);
}
