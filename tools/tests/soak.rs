//! Memory and descriptors per process (`kestrel::flight::resources`, `kestrel bench --soak`): a
//! short realtime flight reads every role process and the supervisor, with plausible numbers,
//! into `report.json` and `report.txt`; the judge tells flat from grown, measured from the
//! settled reading; a bad soak flag is refused before anything flies. No timing is asserted.

use common::{fly, kestrel, temp_dir};
use kestrel::flight::resources::{judge_all, FlatBound, Flatness, ProcessResources, ResourceSample, CSV_FILE, CSV_HEADER, FLAT};
use kestrel::flight::FlightReport;

mod common;

#[test]
fn a_realtime_flight_reads_every_role_and_the_supervisor() {
    let dir = temp_dir("soak-resources");
    // Under the normal scheduler, as every test flies; the readings do not depend on it.
    let report = fly(&["--scenario", "s1", "--mode", "realtime", "--duration", "4", "--priority", "none"], &dir);
    let pid_of = |process: &str| report.resources.iter().find(|p| p.process == process).map(|p| p.pid);
    let expected = [
        ("plant", report.plant.as_ref().map(|p| p.pid)),
        ("observer", report.observer.as_ref().map(|o| o.pid)),
        ("controller 1 (active)", report.controllers.first().map(|c| c.pid)),
        ("monitor", report.monitor.as_ref().map(|m| m.pid)),
        ("supervisor", Some(report.supervisor_pid)),
    ];
    for (process, pid) in expected {
        assert!(pid.is_some(), "the {process} reported its pid");
        assert_eq!(pid_of(process), pid, "the {process} was read, under its own pid: {:#?}", report.resources);
    }
    let order: Vec<&str> = report.resources.iter().map(|p| p.process.as_str()).collect();
    assert_eq!(order, ["plant", "observer", "controller 1 (active)", "monitor", "supervisor"], "in report order");
    for p in &report.resources {
        let (first, last) = (p.first.expect("a first reading"), p.last.expect("a last reading"));
        assert!(p.samples >= 1 && p.unreadable.is_none(), "{p:#?}");
        for s in [first, last] {
            // A process of this program maps megabytes and holds stdin, stdout and stderr at least.
            assert!(s.rss_kib > 0 && s.hwm_kib >= s.rss_kib && s.fds >= 3, "{}: {s:?}", p.process);
        }
        assert!(last.at_s >= first.at_s && last.tick >= first.tick, "{p:#?}");
        assert!(p.max_rss_kib >= last.rss_kib && p.max_fds >= last.fds, "{p:#?}");
        // Four seconds are less than the warm-up: nothing settled, nothing judged.
        assert_eq!((p.settled, p.rss_growth_kib, p.fd_growth), (None, None, None), "{p:#?}");
    }
    assert!(judge_all(&report.resources, &FLAT).iter().all(|j| j.flatness == Flatness::NotJudged));
    // As written, and as printed.
    let run = dir.join(&report.run_id);
    let written = FlightReport::read(&run.join("report.json")).expect("report.json");
    assert_eq!(written.resources, report.resources);
    let text = std::fs::read_to_string(run.join("report.txt")).expect("report.txt");
    let table: Vec<&str> = text.lines().skip_while(|l| *l != "memory and descriptors per process").take(7).collect();
    assert_eq!(table.len(), 7, "the table, its head and a row per process:\n{text}");
    for (row, process) in table[2..].iter().zip(&order) {
        assert!(row.trim_start().starts_with(process), "{row:?} is the {process}'s row");
    }
    // The series: every reading, a row per process, the last one's as in the report.
    let mut csv = csv::Reader::from_path(run.join(CSV_FILE)).expect("resources.csv");
    assert_eq!(csv.headers().expect("a header").iter().collect::<Vec<_>>(), CSV_HEADER);
    let rows: Vec<csv::StringRecord> = csv.records().map(|r| r.expect("a row")).collect();
    assert_eq!(rows.len() as u64, report.resources.iter().map(|p| p.samples).sum::<u64>());
    for p in &report.resources {
        let last = rows.iter().rev().find(|r| r[2] == p.process).expect("the process's rows");
        let (pid, rss_kib, fds) = (last[4].parse::<u32>(), last[5].parse::<u64>(), last[7].parse::<u64>());
        assert_eq!((pid.ok(), rss_kib.ok(), fds.ok()), (Some(p.pid), p.last.map(|l| l.rss_kib), p.last.map(|l| l.fds)));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A process read at `readings` (seconds, KiB, descriptors).
fn process(readings: &[(f64, u64, u64)]) -> ProcessResources {
    let mut p = ProcessResources::new("monitor", "monitor", None, 42);
    for &(at_s, rss_kib, fds) in readings {
        p.record(ResourceSample { at_s, tick: (at_s * 1000.0) as u64, rss_kib, hwm_kib: rss_kib, fds });
    }
    p
}

#[test]
fn the_judge_measures_from_the_settled_reading_and_flags_growth_past_the_bound() {
    let judge = |readings: &[(f64, u64, u64)]| process(readings).judge(&FLAT);
    // Warming up may take anything; from 10 s on, 1 MiB of memory and no descriptor.
    let flat = judge(&[(0.0, 4_000, 20), (10.0, 30_000, 25), (600.0, 30_500, 25), (3599.0, 31_024, 25)]);
    assert_eq!(flat.flatness, Flatness::Flat, "{flat:?}");
    assert!(flat.why.contains("+1024 KiB") && flat.why.contains("from 10 s to 3599 s"), "{}", flat.why);
    assert_eq!(judge(&[(0.0, 30_000, 25), (10.0, 30_000, 25), (20.0, 29_000, 24)]).flatness, Flatness::Flat, "shrinking is flat");
    let grew = judge(&[(0.0, 30_000, 25), (10.0, 30_000, 25), (3599.0, 31_025, 25)]);
    assert_eq!(grew.flatness, Flatness::Grew, "one KiB past the bound: {grew:?}");
    assert!(grew.why.starts_with("resident memory grew by more than 1024 KiB"), "{}", grew.why);
    let leaked = judge(&[(0.0, 30_000, 25), (10.0, 30_000, 25), (3599.0, 30_000, 26)]);
    assert_eq!(leaked.flatness, Flatness::Grew, "one descriptor more: {leaked:?}");
    assert!(leaked.why.contains("descriptors +1 (25 -> 26)"), "{}", leaked.why);
    // A looser bound lets the same readings pass.
    let loose = FlatBound { rss_growth_kib: 4096, fd_growth: 1 };
    assert_eq!(process(&[(0.0, 1, 25), (10.0, 1, 25), (20.0, 2_000, 26)]).judge(&loose).flatness, Flatness::Flat);
    // Too short, or never read: not judged, never called flat.
    assert_eq!(judge(&[(0.0, 30_000, 25), (9.9, 90_000, 90)]).flatness, Flatness::NotJudged);
    let mut unread = process(&[]);
    unread.record_failure("cannot read /proc/42/status: permission denied");
    let never = unread.judge(&FLAT);
    assert_eq!(never.flatness, Flatness::NotJudged);
    assert!(never.why.contains("permission denied"), "{}", never.why);
    // A soak that read no monitor at all says so.
    let missing = kestrel::bench::soak::unread_roles(&[ProcessResources::new("plant", "plant", None, 1)]);
    let roles: Vec<&str> = missing.iter().map(|j| j.process.as_str()).collect();
    assert_eq!(roles, ["observer", "controller", "monitor", "supervisor"]);
    assert!(missing.iter().all(|j| j.flatness == Flatness::NotJudged));
}

#[test]
fn a_bad_soak_flag_is_refused_naming_it_before_anything_flies() {
    let out = common::unused_dir("soak-refused");
    let out_arg = out.to_str().expect("utf-8");
    for (args, says) in [
        (vec!["--duration", "5"], "--duration 5 is not allowed with --soak: expected seconds from 20 to 3600"),
        (vec!["--duration", "7200"], "--duration 7200 is not allowed: expected seconds from 1 to 3600"),
        (vec!["--rate", "7"], "--rate 7 is not allowed"),
        (vec!["--strategies", "busy"], "'--soak' cannot be used with '--strategies"),
        (vec!["--priority", "plant=100"], "--priority"),
    ] {
        let output = kestrel(&[&["bench", "--soak", "--out", out_arg][..], &args].concat());
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{args:?}: bad input; {stderr}");
        assert!(stderr.contains(says) && stderr.lines().count() == 1, "{args:?}: one line saying {says:?}: {stderr}");
        assert!(!out.exists(), "{args:?}: nothing was made");
    }
}
