//! Checks the commands share before they start anything: whole-number flags with their range,
//! durations, and output files that would overwrite an input.

use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::bail;

/// A clap value parser for a whole-number flag in [min, max], with a message that says so
/// (clap's own says "invalid digit found in string" for `-1`).
pub fn whole<T>(min: T, max: T) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static
where
    T: FromStr + PartialOrd + Display + Copy + Send + Sync + 'static,
{
    move |text: &str| match text.trim().parse::<T>() {
        Ok(value) if value >= min && value <= max => Ok(value),
        _ => Err(format!("expected a whole number from {min} to {max}")),
    }
}

/// Files with the flag that names each: `("--out", path)`.
pub type Files<'a> = Vec<(&'static str, &'a Path)>;

/// The most seeds one `sim` or `sweep` runs per scenario, controller (and speed).
pub const MAXIMUM_SEEDS: u64 = 10_000;
/// The most worker threads.
pub const MAXIMUM_THREADS: usize = 1024;

/// Remove the partial output of a failed write, if it is a regular file: never a device
/// (`--out /dev/full`), a pipe or a directory that the command was pointed at.
pub fn remove_partial(path: &Path) {
    if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_file()) {
        let _ = std::fs::remove_file(path);
    }
}

/// What a path names once it exists: the canonical path of the file, or of its folder joined
/// with its name when the file is still to be written. `None` when the folder does not exist
/// either (nothing can be the same file then; writing it fails on its own).
fn identity(path: &Path) -> Option<PathBuf> {
    if let Ok(canonical) = std::fs::canonicalize(path) {
        return Some(canonical);
    }
    let name = path.file_name()?;
    let parent = match path.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => parent,
        _ => Path::new("."),
    };
    Some(std::fs::canonicalize(parent).ok()?.join(name))
}

/// Whether two existing paths are one file (hard links included).
fn same_inode(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Refuse, before anything is written, an output that is one of the inputs or another output:
/// writing it would truncate what the command is about to read, or the record it just wrote.
/// Each path comes with its flag (`("--out", path)`). Compared by canonical path (symbolic
/// links and `./` resolved) and, for files that exist, by inode (hard links).
pub fn refuse_same_file(inputs: &[(&str, &Path)], outputs: &[(&str, &Path)]) -> anyhow::Result<()> {
    for (i, &(flag, output)) in outputs.iter().enumerate() {
        let Some(written) = identity(output) else { continue };
        let earlier = inputs.iter().map(|&(f, p)| (f, p, true)).chain(outputs[..i].iter().map(|&(f, p)| (f, p, false)));
        for (other_flag, other, is_input) in earlier {
            let same = identity(other).is_some_and(|o| o == written) || same_inode(output, other);
            if same {
                let what = if is_input { "an input" } else { "another output" };
                bail!(
                    "{flag} {} is the same file as {other_flag} {}: refusing to overwrite {what}; give {flag} another path",
                    output.display(),
                    other.display()
                );
            }
        }
    }
    Ok(())
}

/// A duration, `50ms`, `2s`, `300us`, from 1 µs to an hour: nanoseconds.
pub fn parse_duration(text: &str) -> Option<u64> {
    let (number, scale) =
        [("us", 1e3), ("ms", 1e6), ("s", 1e9)].into_iter().find_map(|(unit, scale)| Some((text.strip_suffix(unit)?, scale)))?;
    let ns = number.parse::<f64>().ok().filter(|n| n.is_finite())? * scale;
    (1e3..=3.6e12).contains(&ns).then_some(ns.round() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whole_numbers_in_range() {
        let seeds = whole(1u64, 10);
        assert_eq!(seeds("3"), Ok(3));
        assert_eq!(seeds(" 10 "), Ok(10));
        for bad in ["0", "11", "-1", "1.5", "x", ""] {
            assert_eq!(seeds(bad), Err("expected a whole number from 1 to 10".to_string()), "{bad}");
        }
    }

    #[test]
    fn an_output_that_is_an_input_is_refused() {
        let dir = std::env::temp_dir().join(format!("kestrel-checks-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let input = dir.join("a.csv");
        std::fs::write(&input, "t\n").unwrap();
        let link = dir.join("link.csv");
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(&input, &link).unwrap();
        let hard = dir.join("hard.csv");
        let _ = std::fs::remove_file(&hard);
        std::fs::hard_link(&input, &hard).unwrap();
        let dotted = dir.join(".").join("a.csv");
        for same in [&input, &link, &hard, &dotted] {
            let error = refuse_same_file(&[("--thrusts", &input)], &[("--out", same)]).unwrap_err().to_string();
            assert!(error.starts_with("--out ") && error.contains("--thrusts"), "{error}");
        }
        let other = dir.join("b.csv");
        refuse_same_file(&[("--thrusts", &input)], &[("--out", &other)]).unwrap();
        let error = refuse_same_file(&[], &[("--trajectory", &other), ("--json", &other)]).unwrap_err().to_string();
        assert!(error.contains("another output"), "{error}");
        refuse_same_file(&[("--config", &input)], &[("--out", &dir.join("no-such-dir").join("x"))]).unwrap();
        assert_eq!(std::fs::read_to_string(&input).unwrap(), "t\n", "nothing written");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
