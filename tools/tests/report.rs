//! Run records: the MCAP flight log read back with the `mcap` crate's
//! own reader (every channel, a whole tick per sample and digests between, truth bit-equal to the
//! CSV `kestrel report --csv` derives), `kestrel report`
//! reproducing the run's `report.json` from its records, `--compare` naming equal digests or the
//! first differing tick, the HTML page (one file, every table, nothing fetched, read top-down:
//! headless Chromium finds the first plot within 1200 px), a damaged
//! flight log refused with its file and offset, a cut one (a SIGKILLed monitor's among them)
//! reported as partial up to its last complete chunk, and a FIFO or a device refused at once.
//! Each flight has its own run directory and leaves nothing in /dev/shm; flights run one at a
//! time.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use graph::messages as pb;
use prost::Message as _;
use serde_json::Value;

const TOPICS: [&str; 6] = ["/sensors", "/truth", "/estimate", "/command", "/deadline_ledger", "/events"];
const DURATION: &str = "2";

/// One flight at a time: the loop's timing is not shared with another flight's.
static FLYING: Mutex<()> = Mutex::new(());

mod common;

use common::{kestrel, temp_dir, KESTREL};

/// Fly and return the run directory; asserts the flight succeeded and left nothing behind.
fn fly(dir: &Path, mode: &str, controller: &str, seed: u64) -> PathBuf {
    fly_with(dir, mode, controller, seed, &[])
}

/// [`fly`] with more flags.
fn fly_with(dir: &Path, mode: &str, controller: &str, seed: u64, more: &[&str]) -> PathBuf {
    let _one = FLYING.lock().unwrap_or_else(|e| e.into_inner());
    let seed = seed.to_string();
    let mut args =
        vec!["--scenario", "s1", "--wind", "20", "--controller", controller, "--seed", &seed, "--mode", mode, "--duration", DURATION];
    args.extend(more);
    let report = common::fly(&args, dir);
    dir.join(report.run_id)
}

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).expect("JSON")
}

/// The tests that read the shared realtime flight: the last of them to finish removes it.
const SHARED_RUN_READERS: usize = 4;
static SHARED_RUN_READERS_LEFT: AtomicUsize = AtomicUsize::new(SHARED_RUN_READERS);

/// A realtime flight shared by the tests that only read it, flown by the first of them. Each
/// holds it for its duration; when the last one lets go (even by a panic), the flight's
/// directory goes. A filtered run (`cargo test NAME`) that leaves readers out leaves it behind.
struct SharedRun(&'static PathBuf);

impl std::ops::Deref for SharedRun {
    type Target = PathBuf;
    fn deref(&self) -> &PathBuf {
        self.0
    }
}

impl Drop for SharedRun {
    fn drop(&mut self) {
        if SHARED_RUN_READERS_LEFT.fetch_sub(1, Ordering::SeqCst) == 1 {
            if let Some(dir) = self.0.parent() {
                let _ = std::fs::remove_dir_all(dir);
            }
        }
    }
}

fn realtime_run() -> SharedRun {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    SharedRun(RUN.get_or_init(|| fly(&temp_dir("realtime"), "realtime", "dsmndobc", 5)))
}

/// CSV rows as (header name -> column index, rows of text cells).
fn csv(path: &Path) -> (BTreeMap<String, usize>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("csv");
    let mut lines = text.lines();
    let header = lines.next().expect("header").split(',').enumerate().map(|(i, n)| (n.to_string(), i)).collect();
    (header, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

/// Per topic, its messages as (log time, publish time, protobuf bytes).
type Messages = BTreeMap<String, Vec<(u64, u64, Vec<u8>)>>;

/// The channels and the messages of each topic, as the `mcap` crate's reader yields them.
fn read_with_mcap(path: &Path) -> (Vec<String>, Messages) {
    let bytes = std::fs::read(path).expect("flight log");
    let summary = mcap::Summary::read(&bytes).expect("a summary").expect("the writer wrote one");
    let mut channels: Vec<String> = summary.channels.values().map(|c| c.topic.clone()).collect();
    channels.sort();
    for channel in summary.channels.values() {
        let schema = channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "protobuf", "{}: a schema generic tools decode", channel.topic);
        assert_eq!(channel.message_encoding, "protobuf", "{}", channel.topic);
        let set = prost_types::FileDescriptorSet::decode(&schema.data[..]).expect("the schema is a FileDescriptorSet");
        assert!(set.file.iter().any(|f| schema.name.starts_with(&format!("{}.", f.package()))), "{}: {}", channel.topic, schema.name);
    }
    let mut messages = Messages::new();
    for message in mcap::MessageStream::new(&bytes).expect("a stream") {
        let message = message.expect("every message reads");
        messages.entry(message.channel.topic.clone()).or_default().push((message.log_time, message.publish_time, message.data.to_vec()));
    }
    (channels, messages)
}

/// The truth columns of the CSV against the truth messages, bit for bit.
fn assert_truth_equals_csv(messages: &[(u64, u64, Vec<u8>)], csv_path: &Path) {
    let (columns, rows) = csv(csv_path);
    assert!(!messages.is_empty() && messages.len() <= rows.len(), "truth messages of the CSV's rows");
    let state = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "phidot", "thetadot", "psidot"];
    let disturbance = [("d_x", "x"), ("d_y", "y"), ("d_z", "z"), ("d_phi", "phi"), ("d_theta", "theta"), ("d_psi", "psi")];
    for (log_time, publish_time, data) in messages {
        let truth = pb::Truth::decode(&data[..]).expect("a kestrel.Truth");
        // The CSV has a row per tick, from tick 0.
        let row = &rows[truth.header.tick as usize];
        let cell = |name: &str| row[columns[name]].parse::<f64>().expect("a number").to_bits();
        let tick = truth.header.tick;
        let time = truth.header.sim_time;
        assert_eq!(time.to_bits(), cell("t"), "tick {tick}");
        assert_eq!(*log_time, (time * 1e9).round() as u64, "log time is the simulated time");
        assert_eq!(*publish_time, truth.header.publish_ns, "publish time is the monotonic stamp");
        for (name, value) in state.iter().zip(truth.state.to_array()) {
            assert_eq!(value.to_bits(), cell(name), "tick {tick} state {name}");
        }
        for ((column, name), value) in disturbance.iter().zip(truth.disturbance_array()) {
            assert_eq!(value.to_bits(), cell(column), "tick {tick} disturbance {name}");
        }
        assert_eq!(truth.ground_effect.to_bits(), cell("ground_effect"));
    }
}

/// The record is sized for long flights: a default run directory stays under 15 MB a minute
/// (the flight log holds a whole tick per sample and digests between; no CSV unless asked).
#[test]
fn a_default_run_directory_stays_under_15_mb_a_minute() {
    let dir = temp_dir("size");
    let report = {
        let _one = FLYING.lock().unwrap_or_else(|e| e.into_inner());
        common::fly(&["--mode", "lockstep", "--duration", "20"], &dir)
    };
    let run = dir.join(&report.run_id);
    let bytes: u64 =
        std::fs::read_dir(&run).expect("the run directory").map(|e| e.expect("an entry").metadata().expect("metadata").len()).sum();
    let per_minute = bytes as f64 * 3.0;
    println!("run directory of a 20 s flight: {bytes} bytes, {:.1} MB a minute", per_minute / 1e6);
    assert!(!run.join("trajectory.csv").exists(), "no trajectory.csv unless [record] trajectory = true");
    assert!(per_minute < 15e6, "{:.1} MB a minute", per_minute / 1e6);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn flight_log_reads_back_with_the_mcap_reader_a_whole_tick_per_sample_digests_between_truth_equal_to_the_csv() {
    let dir = temp_dir("lockstep");
    let run = fly(&dir, "lockstep", "dsmndobc", 1);
    let report = json(&run.join("report.json"));
    let ticks = report["plant"]["ticks"].as_u64().expect("ticks");
    assert_eq!(ticks, 2000);
    let every = graph::config::RecordConfig::default().sample_every;
    assert!(every > 1, "the default record holds digests between its samples");
    let (channels, messages) = read_with_mcap(&run.join("flight.mcap"));
    let mut expected: Vec<String> = TOPICS.map(String::from).to_vec();
    expected.extend(
        [
            graph::flight_log::POSE_TOPIC,
            graph::flight_log::REFERENCE_TOPIC,
            graph::flight_log::SCENE_TOPIC,
            graph::flight_log::TRAIL_TOPIC,
            graph::flight_log::REFERENCE_PATH_TOPIC,
            graph::flight_log::LOG_TOPIC,
        ]
        .map(String::from),
    );
    expected.sort();
    assert_eq!(channels, expected, "every channel present");
    let samples: Vec<u64> = (0..ticks).step_by(every as usize).collect();
    assert_eq!(messages[graph::flight_log::POSE_TOPIC].len(), samples.len(), "a pose per sample");
    assert_eq!(messages[graph::flight_log::REFERENCE_TOPIC].len(), samples.len(), "a reference pose per sample");
    assert_eq!(messages[graph::flight_log::SCENE_TOPIC].len() as u64, ticks.div_ceil(1000), "a scene at every chunk's start");
    let paths_sent = ticks.div_ceil((graph::flight_log::TRAIL_PERIOD * 1000.0).round() as u64) as usize;
    assert_eq!(messages[graph::flight_log::TRAIL_TOPIC].len(), paths_sent, "the trail every TRAIL_PERIOD");
    assert_eq!(messages[graph::flight_log::REFERENCE_PATH_TOPIC].len(), paths_sent, "the reference path every TRAIL_PERIOD");
    let ticks_of = |topic: &str| -> Vec<u64> {
        messages[topic]
            .iter()
            .map(|(_, _, data)| match topic {
                "/sensors" => pb::Sensors::decode(&data[..]).map(|m| m.header.tick),
                "/truth" => pb::Truth::decode(&data[..]).map(|m| m.header.tick),
                "/estimate" => pb::Estimate::decode(&data[..]).map(|m| m.header.tick),
                "/command" => pb::Command::decode(&data[..]).map(|m| m.header.tick),
                _ => pb::DeadlineLedger::decode(&data[..]).map(|m| m.tick),
            })
            .map(|tick| tick.expect("a kestrel message"))
            .collect()
    };
    for topic in &TOPICS[..4] {
        assert_eq!(ticks_of(topic), samples, "{topic}: a message at every sample, in tick order");
    }
    assert_eq!(ticks_of("/deadline_ledger"), (0..ticks).collect::<Vec<_>>(), "a ledger row per tick, in order");
    assert!(!messages.contains_key("/events"), "no swap, no event");
    let ledger: Vec<pb::DeadlineLedger> = messages["/deadline_ledger"]
        .iter()
        .map(|(_, _, data)| pb::DeadlineLedger::decode(&data[..]).expect("a kestrel.DeadlineLedger"))
        .collect();
    assert!(ledger.iter().all(|row| !row.missed && row.applied_generation == Some(1)), "lockstep: no miss, generation 1");
    assert!(ledger.iter().all(|row| row.latency_ns.end_to_end.is_some_and(|v| v > 0)), "end to end measured every tick");
    for row in &ledger {
        let digested = !row.tick.is_multiple_of(every);
        assert_eq!(row.truth_digest.is_some(), digested, "tick {}: the truth's digest where the log lacks it", row.tick);
        assert_eq!(row.signal_digest.is_some(), digested, "tick {}", row.tick);
        assert_eq!((row.estimated(), row.answered()), if digested { (true, 1) } else { (false, 0) }, "tick {}", row.tick);
    }
    // `kestrel report --csv`: every tick's row, from the re-run log checked against its digests.
    let rows = common::trajectory_rows(&run);
    assert_eq!(rows.len() as u64, ticks, "a row per tick");
    assert_truth_equals_csv(&messages["/truth"], &run.join("derived").join("trajectory.csv"));

    // `[record] sample_every = 1`: every channel a message per tick; with `trajectory = true` the
    // monitor writes the CSV as it goes, the very rows `kestrel report --csv` derives.
    let config = dir.join("every-tick.toml");
    std::fs::write(&config, "[record]\nsample_every = 1\ntrajectory = true\n").expect("write the configuration");
    let whole = fly_with(&dir, "lockstep", "dsmndobc", 1, &["--config", config.to_str().unwrap()]);
    let (_, messages) = read_with_mcap(&whole.join("flight.mcap"));
    for topic in TOPICS[..5].iter().chain(&[graph::flight_log::POSE_TOPIC, graph::flight_log::REFERENCE_TOPIC]) {
        assert_eq!(messages[*topic].len() as u64, ticks, "{topic}: a message per tick");
    }
    let live = std::fs::read_to_string(whole.join("trajectory.csv")).expect("the monitor's trajectory.csv");
    assert_eq!(live.lines().skip(1).collect::<Vec<_>>(), rows.iter().map(String::as_str).collect::<Vec<_>>(), "the same rows");
    assert_truth_equals_csv(&messages["/truth"], &whole.join("trajectory.csv"));

    // `kestrel sim --flight-log`: the same four channels from the in-process loop.
    let (mcap_path, csv_path) = (dir.join("sim.mcap"), dir.join("sim.csv"));
    let output = kestrel(&[
        "sim",
        "--scenario",
        "s1",
        "--wind",
        "20",
        "--controller",
        "dsmndobc",
        "--duration",
        "1",
        "--threads",
        "1",
        "--trajectory",
        csv_path.to_str().unwrap(),
        "--flight-log",
        mcap_path.to_str().unwrap(),
    ]);
    assert!(output.status.success(), "sim failed: {}", String::from_utf8_lossy(&output.stderr));
    let (channels, messages) = read_with_mcap(&mcap_path);
    assert_eq!(
        channels,
        ["/command", "/estimate", "/reference/path", "/reference/pose", "/scene", "/sensors", "/truth", "/vehicle/pose", "/vehicle/trail"]
    );
    let drawn_paths = ["/reference/path", "/vehicle/trail"];
    for topic in channels.iter().filter(|t| *t != "/scene" && !drawn_paths.contains(&t.as_str())) {
        assert_eq!(messages[topic].len(), 1000, "{topic}: a message per tick");
    }
    assert_eq!(messages["/scene"].len(), 1, "one chunk, one scene");
    for topic in drawn_paths {
        assert_eq!(messages[topic].len(), 2, "{topic}: at 0 and 0.5 s");
    }
    assert_truth_equals_csv(&messages["/truth"], &csv_path);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_rebuilds_the_runs_own_report_json_figures_exactly() {
    let run = realtime_run();
    let out = temp_dir("rebuilt");
    let output = kestrel(&["report", run.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(output.status.success(), "report failed: {}", String::from_utf8_lossy(&output.stderr));
    let report = json(&run.join("report.json"));
    let rebuilt = json(&out.join("rebuilt.json"));
    let monitor = &report["monitor"];
    for key in [
        "ticks",
        "tracking_rms",
        "tracking_max",
        "saturation",
        "ledger",
        "misses",
        "platform_misses",
        "runtime_misses",
        "miss_ticks",
        "truth_digest",
    ] {
        assert!(!rebuilt[key].is_null(), "rebuilt.json has {key}");
        assert_eq!(rebuilt[key], monitor[key], "{key}: rebuilt from flight.mcap = report.json");
    }
    let dropped = &report["monitor"]["dropped"];
    if ["sensors", "truth", "estimate", "command"].iter().all(|channel| dropped[*channel] == 0) {
        assert_eq!(rebuilt["truth_digest"], report["plant"]["truth_digest"], "nothing dropped: the plant's own digest");
    }
    // The text report rebuilt from the records is the flight's own, line for line.
    let text = String::from_utf8_lossy(&output.stdout);
    let original = std::fs::read_to_string(run.join("report.txt")).expect("report.txt");
    assert!(text.starts_with(&original), "the rebuilt text report equals report.txt:\n{text}\n---\n{original}");
    assert!(text.contains("equal to report.json"), "{text}");
    for plot in ["tracking", "path3d", "disturbance", "latency", "misses"] {
        let bytes = std::fs::read(out.join("plots").join(format!("{plot}.png"))).unwrap_or_else(|e| panic!("{plot}.png: {e}"));
        assert!(bytes.starts_with(b"\x89PNG"), "{plot}.png is a PNG");
    }
    let _ = std::fs::remove_dir_all(&out);
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

#[test]
fn html_page_is_one_file_read_top_down_in_chromium_with_every_table_and_nothing_to_fetch() {
    let run = realtime_run();
    let out = temp_dir("html");
    let output = kestrel(&["report", run.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(output.status.success(), "report failed: {}", String::from_utf8_lossy(&output.stderr));
    let html = std::fs::read_to_string(out.join("report.html")).expect("report.html");
    assert!(!html.contains("http://") && !html.contains("https://"), "no address to fetch");
    assert!(!html.contains("<link") && !html.contains("<script") && !html.contains("url("), "no stylesheet, script or font from elsewhere");
    let sources: Vec<&str> = html.split("src=\"").skip(1).collect();
    assert!(sources.len() >= 5, "the plots are in the page");
    for source in &sources {
        let data = source.strip_prefix("data:image/png;base64,").expect("every image is embedded as a data URI");
        let encoded = &data[..data.find('"').expect("closing quote")];
        assert!(encoded.starts_with("iVBORw0KGgo"), "a base64 PNG");
    }
    // Every table of the text report, row by row, cell by cell.
    let text = String::from_utf8_lossy(&output.stdout);
    let titles = [
        "placement and priority as granted (read back)",
        "environment",
        "deadline ledger (µs)",
        "tracking",
        "flight log (flight.mcap)",
        "swap and failover events",
    ];
    let lines: Vec<&str> = text.lines().collect();
    for title in titles {
        assert!(html.contains(&format!("<caption>{}</caption>", escape(title))), "the page has the table {title:?}");
        let start = lines.iter().position(|l| l.starts_with(title)).unwrap_or_else(|| panic!("the text report has {title:?}"));
        // Rows are indented by exactly two spaces; the column names under a title that stands
        // on its own line by more, and a note is in parentheses.
        let rows =
            lines[start + 1..].iter().take_while(|l| l.starts_with("  ")).filter(|l| !l[2..].starts_with(' ') && !l[2..].starts_with('('));
        let mut count = 0;
        for row in rows {
            let cells: Vec<&str> = row.trim().split("  ").map(str::trim).filter(|c| !c.is_empty()).collect();
            let mut expected = format!("<tr><th>{}</th>", escape(cells[0]));
            for cell in &cells[1..] {
                expected += &format!("<td>{}</td>", escape(cell));
            }
            expected += "</tr>";
            assert!(html.contains(&expected), "table {title:?}: the page has the row {expected}");
            count += 1;
        }
        assert!(count > 0 || title == "swap and failover events", "table {title:?} has rows in the text");
    }
    // Read top-down: the outcome, then the plots, then the tables; the configuration and the
    // placement folded; no title twice, no text report repeated.
    let at = |needle: &str| html.find(needle).unwrap_or_else(|| panic!("the page has {needle:?}"));
    assert!(at("Outcome: ") < at("<h2>Plots</h2>") && at("<h2>Plots</h2>") < at("<h2>Tables</h2>"), "outcome, plots, tables");
    assert!(at("<caption>deadline ledger (µs)</caption>") > at("<h2>Tables</h2>"));
    assert!(at("<details><summary>Configuration (config.toml)</summary><pre>") > at("<h2>Tables</h2>"), "the configuration folded");
    assert!(at("<caption>environment</caption>") > at("<details>"), "the environment folded");
    assert_eq!(html.matches("<pre>").count(), 1, "one preformatted block, the configuration: no text report repeated");
    let captions: Vec<&str> = html.split("<caption>").skip(1).map(|c| &c[..c.find("</caption>").expect("closed")]).collect();
    for caption in &captions {
        assert_eq!(captions.iter().filter(|c| *c == caption).count(), 1, "the title {caption:?} once");
        assert!(!html.contains(&format!("<th>{caption}</th>")), "the title {caption:?} is not also a column head");
    }
    let top = first_plot_top_in_chromium(&out.join("report.html"));
    assert!(top <= 1200, "the first plot starts {top} px down the page, not within the first 1200 px");
    let _ = std::fs::remove_dir_all(&out);
}

/// Where the page's first plot starts, in CSS pixels from the top, as headless Chromium (Debian's
/// `chromium`, which `.ci/run` installs) lays the page out in a 1280 px wide window. A copy of
/// the page gets a script that writes the measure into its title once every image is loaded
/// (and fails when the plot did not decode); Chromium prints the DOM.
fn first_plot_top_in_chromium(page: &Path) -> u64 {
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    assert!(Path::new(&chromium).exists(), "{chromium} is missing: install Debian's chromium package (./test.sh does), or set CHROMIUM");
    let dir = temp_dir("chromium");
    let measured = dir.join("measured.html");
    let probe = "<script>window.addEventListener('load', () => { const img = document.querySelector('figure img'); \
                 document.title = img && img.naturalWidth > 0 ? 'top ' + Math.round(img.getBoundingClientRect().top + window.scrollY) \
                 : 'no plot'; });</script></body>";
    let html = std::fs::read_to_string(page).expect("report.html");
    std::fs::write(&measured, html.replace("</body>", probe)).expect("write the measured copy");
    let run = |attempt: u32| {
        Command::new(&chromium)
            .args(["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking"])
            .args(["--disable-component-update", "--disable-sync", "--window-size=1280,1024", "--virtual-time-budget=10000"])
            .arg(format!("--user-data-dir={}", dir.join(format!("profile-{attempt}")).display()))
            .arg("--dump-dom")
            .arg(format!("file://{}", measured.display()))
            .stdin(Stdio::null())
            .output()
            .expect("chromium runs")
    };
    // A browser that prints no DOM at all crashed (under the suite's load its zygote was seen
    // to lose its pipe): that says nothing of the page, so it is started again, three times at
    // most. A DOM without the measure fails at once.
    let mut output = run(1);
    for attempt in 2..=3 {
        if !output.stdout.is_empty() {
            break;
        }
        output = run(attempt);
    }
    let dom = String::from_utf8_lossy(&output.stdout);
    let title = dom.split("<title>").nth(1).and_then(|t| t.split("</title>").next()).unwrap_or("");
    let _ = std::fs::remove_dir_all(&dir);
    let top = title
        .strip_prefix("top ")
        .unwrap_or_else(|| panic!("Chromium measured no plot (title {title:?}); stderr: {}", String::from_utf8_lossy(&output.stderr)));
    top.parse().expect("a whole number of pixels")
}

/// The first tick at which two trajectory CSVs differ in their truth columns, found apart from
/// `kestrel report`: the CSV writes the shortest round-trip form, so equal text is equal bits.
fn first_differing_truth_row(a: &Path, b: &Path) -> Option<u64> {
    // Each run's CSV as `kestrel report --csv` derives it into `RUN/derived`.
    let (_, _) = (common::trajectory_rows(a), common::trajectory_rows(b));
    let (columns, rows_a) = csv(&a.join("derived").join("trajectory.csv"));
    let (_, rows_b) = csv(&b.join("derived").join("trajectory.csv"));
    let truth: Vec<usize> = [
        "t",
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
        "phi",
        "theta",
        "psi",
        "phidot",
        "thetadot",
        "psidot",
        "d_x",
        "d_y",
        "d_z",
        "d_phi",
        "d_theta",
        "d_psi",
        "ground_effect",
    ]
    .iter()
    .map(|c| columns[*c])
    .collect();
    rows_a.iter().zip(&rows_b).position(|(ra, rb)| truth.iter().any(|&i| ra[i] != rb[i])).map(|k| k as u64)
}

#[test]
fn compare_reports_equal_digests_or_names_the_first_differing_tick() {
    let dir = temp_dir("compare");
    let first = fly(&dir, "lockstep", "dsmndobc", 1);
    let again = fly(&dir, "lockstep", "dsmndobc", 1);
    let other_seed = fly(&dir, "lockstep", "dsmndobc", 2);
    let other_law = fly(&dir, "lockstep", "pd", 1);
    let compare = |a: &Path, b: &Path| {
        let out = dir.join(format!("compare-{}", b.file_name().unwrap().to_string_lossy()));
        let output = kestrel(&["report", "--compare", a.to_str().unwrap(), b.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert!(output.status.success(), "compare failed: {}", String::from_utf8_lossy(&output.stderr));
        for file in ["tracking-compare.png", "latency-compare.png", "compare.html"] {
            assert!(out.join(file).exists(), "{file} written");
        }
        String::from_utf8_lossy(&output.stdout).into_owned()
    };
    let same = compare(&first, &again);
    let digest = json(&first.join("report.json"))["plant"]["truth_digest"].as_str().expect("digest").to_string();
    assert!(same.contains(&format!("truth digests equal ({digest})")), "same seed: equal digests\n{same}");
    assert!(same.contains("the two configurations are the same, key for key"), "{same}");
    for (other, what) in [(&other_seed, "another seed"), (&other_law, "another controller")] {
        let text = compare(&first, other);
        let expected = first_differing_truth_row(&first, other).expect("the runs differ");
        assert!(text.contains("truth digests DIFFER"), "{what}: {text}");
        assert!(text.contains(&format!("first differing tick {expected}:")), "{what}: names tick {expected}\n{text}");
        assert!(text.contains("tracking, A against B"), "{what}: the tables side by side");
        if what == "another controller" {
            assert!(expected > 0, "the same seed starts from the same truth");
        }
        // The cause is named, and the configurations diffed: the seed or the controller.
        let (key, a, b) = if what == "another seed" { ("flight.seed", "1", "2") } else { ("flight.controller", "dsmndobc", "pd") };
        assert!(text.contains(&format!("cause: their configurations differ ({key}")), "{what}: the cause\n{text}");
        let row = text.lines().find(|l| l.trim_start().starts_with(key)).unwrap_or_else(|| panic!("{what}: a row for {key}\n{text}"));
        assert_eq!(row.split_whitespace().collect::<Vec<_>>(), [key, a, b], "{what}: {row}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The byte offset `text` names ("byte offset N").
fn offset_named(text: &str) -> Option<u64> {
    text.split("byte offset ").nth(1).and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next()).and_then(|n| n.parse().ok())
}

/// A run directory `dir/case` with the shared run's report.json and config.toml and `content`
/// as its flight log; the log's path.
fn run_with_log(source: &Path, dir: &Path, case: &str, content: &[u8]) -> (PathBuf, PathBuf) {
    let run = dir.join(case.replace(' ', "-"));
    std::fs::create_dir_all(&run).expect("run dir");
    for file in ["report.json", "config.toml"] {
        std::fs::copy(source.join(file), run.join(file)).expect("copy");
    }
    let log = run.join("flight.mcap");
    std::fs::write(&log, content).expect("damaged copy");
    (run, log)
}

#[test]
fn a_damaged_flight_log_gets_an_error_naming_the_file_and_the_offset() {
    let source = realtime_run();
    let bytes = std::fs::read(source.join("flight.mcap")).expect("flight log");
    let summary = mcap::Summary::read(&bytes).expect("the summary reads").expect("there is one");
    let footer = mcap::read::footer(&bytes).expect("a footer");
    let dir = temp_dir("damaged");
    let flipped = |at: usize| {
        let mut copy = bytes.clone();
        copy[at] ^= 0x5a;
        copy
    };
    // The first chunk of messages (the first chunk holds the declarations alone: the metadata
    // records closed it).
    let first_with_messages = summary.chunk_indexes.iter().find(|c| !c.message_index_offsets.is_empty()).expect("a chunk of messages");
    let mut mid_chunk = bytes.clone();
    // Well inside it, in its compressed data.
    let middle = (first_with_messages.chunk_start_offset + first_with_messages.chunk_length / 2) as usize;
    for byte in &mut mid_chunk[middle..middle + 100] {
        *byte ^= 0x5a;
    }
    // The first entry of its first message index: a log time.
    let message_index = *first_with_messages.message_index_offsets.values().next().expect("a message index") as usize + 9 + 2 + 4 + 3;
    let cases: [(&str, Vec<u8>); 8] = [
        ("corrupt inside a chunk", mid_chunk),
        ("not an MCAP file", b"t,x,y,z\n0,0,0,2\n".to_vec()),
        ("empty", Vec::new()),
        ("flipped in a message index", flipped(message_index)),
        ("flipped in the summary", flipped(footer.summary_start as usize + 40)),
        ("flipped in a chunk index", flipped(footer.summary_offset_start as usize - 30)),
        ("flipped in the footer", flipped(bytes.len() - 8 - 12)),
        ("doubled", [bytes.clone(), bytes.clone()].concat()),
    ];
    for (case, content) in cases {
        let (run, log) = run_with_log(&source, &dir, case, &content);
        let output = kestrel(&["report", run.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{case}: a clear failure\n{stderr}");
        assert!(!stderr.contains("panicked"), "{case}: no panic\n{stderr}");
        assert!(stderr.contains(&log.display().to_string()), "{case}: names the file\n{stderr}");
        let offset = offset_named(&stderr).unwrap_or_else(|| panic!("{case}: names the offset\n{stderr}"));
        assert!(offset <= content.len() as u64, "{case}: offset {offset} inside the {} bytes", content.len());
        assert!(!run.join("report.html").exists(), "{case}: nothing written from a damaged log");
    }
    // A log cut short (its writer never finished it) is no damage: what its complete chunks
    // hold is rebuilt, and the report says where it ends, naming the file and the offset.
    let ticks = json(&source.join("report.json"))["monitor"]["ticks"].as_u64().expect("ticks");
    let last_chunk = summary.chunk_indexes.last().expect("a chunk");
    let inside_the_last_chunk = (last_chunk.chunk_start_offset + last_chunk.chunk_length / 2) as usize;
    let cuts: [(&str, Vec<u8>, bool); 2] = [
        ("truncated in the data", bytes[..inside_the_last_chunk].to_vec(), false),
        ("truncated in the summary", bytes[..bytes.len() - 20].to_vec(), true),
    ];
    for (case, content, every_tick) in cuts {
        let (run, log) = run_with_log(&source, &dir, case, &content);
        let output = kestrel(&["report", run.to_str().unwrap()]);
        let (stdout, stderr) = (String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
        assert!(output.status.success(), "{case}: the ticks it holds are reported\n{stderr}");
        assert!(!stderr.contains("panicked"), "{case}: no panic\n{stderr}");
        let line =
            stdout.lines().find(|l| l.starts_with("partial: ends at tick ")).unwrap_or_else(|| panic!("{case}: says partial\n{stdout}"));
        assert!(line.contains(&log.display().to_string()), "{case}: names the file\n{line}");
        let offset = offset_named(line).unwrap_or_else(|| panic!("{case}: names the offset\n{line}"));
        assert!(offset <= content.len() as u64, "{case}: offset {offset} inside the {} bytes", content.len());
        let last: u64 = line["partial: ends at tick ".len()..].split(' ').next().and_then(|n| n.parse().ok()).expect("a tick");
        assert_eq!((last + 1) % 1000, 0, "{case}: ends with a chunk, a second of flight each\n{line}");
        if every_tick {
            assert_eq!(last + 1, ticks, "{case}: the data section is whole\n{line}");
        } else {
            assert!(last + 1 < ticks, "{case}: the ticks after the cut are not claimed\n{line}");
        }
        assert!(stdout.contains("a partial log cannot reproduce report.json"), "{case}: no claim of equality\n{stdout}");
        assert!(!stdout.contains("equal to report.json"), "{case}: no claim of equality\n{stdout}");
        assert!(stdout.contains(&format!("the misses up to tick {last} agree with report.json")), "{case}: the misses it holds\n{stdout}");
        let rebuilt = json(&run.join("rebuilt.json"));
        assert_eq!(rebuilt["ticks"], last + 1, "{case}: rebuilt from the ticks it holds");
        assert_eq!(rebuilt["partial"]["last_tick"], last, "{case}");
        for plot in ["tracking", "path3d", "disturbance", "latency", "misses"] {
            assert!(run.join("plots").join(format!("{plot}.png")).exists(), "{case}: {plot}.png written");
        }
        let html = std::fs::read_to_string(run.join("report.html")).expect("report.html");
        assert!(html.contains("partial: ends at tick"), "{case}: the page says partial");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kestrel report` on a run whose flight.mcap is a FIFO, a device or a directory: refused at
/// once (nothing blocks on the FIFO, nothing reads /dev/zero), naming the path.
#[test]
fn a_flight_log_that_is_a_fifo_or_a_device_is_refused_at_once_naming_the_path() {
    let source = realtime_run();
    let dir = temp_dir("not-a-file");
    for case in ["fifo", "dev-zero", "directory"] {
        let (run, log) = run_with_log(&source, &dir, case, b"");
        std::fs::remove_file(&log).expect("rm");
        match case {
            "fifo" => {
                let name = std::ffi::CString::new(log.to_str().unwrap()).unwrap();
                // SAFETY: mkfifo with a NUL-terminated path.
                assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0, "mkfifo");
            }
            "dev-zero" => std::os::unix::fs::symlink("/dev/zero", &log).expect("symlink"),
            _ => std::fs::create_dir(&log).expect("dir"),
        }
        let started = Instant::now();
        let mut child = Command::new(KESTREL)
            .args(["report", run.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("kestrel report starts");
        while child.try_wait().expect("wait").is_none() {
            if started.elapsed() > Duration::from_secs(30) {
                let _ = child.kill();
                panic!("{case}: kestrel report still reading after 30 s");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let output = child.wait_with_output().expect("output");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "{case}: refused\n{stderr}");
        assert!(
            stderr.contains(&log.display().to_string()) && stderr.contains("not a regular file"),
            "{case}: names the path and why\n{stderr}"
        );
        assert!(started.elapsed() < Duration::from_secs(10), "{case}: refused at once, not after {:?}", started.elapsed());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A realtime flight whose monitor is SIGKILLed midway: its flight log reads as partial up to
/// its last complete chunk (a chunk per second of flight, pushed to the file as it closes), and
/// `kestrel report` rebuilds and plots what it holds, saying where it ends.
#[test]
fn a_sigkilled_monitors_log_reads_as_partial_up_to_its_last_complete_chunk() {
    let _one = FLYING.lock().unwrap_or_else(|e| e.into_inner());
    let dir = temp_dir("monitor-killed");
    let args = ["--scenario", "s1", "--wind", "20", "--mode", "realtime", "--duration", "6"];
    let mut flight = common::start(&args, &dir, Stdio::null());
    let run = dir.join(&flight.run_id);
    flight.kill_after_start("monitor", Duration::from_millis(3500));
    let (_, report) = flight.finish();
    let log = graph::flight_log::read(&run.join("flight.mcap")).expect("the log of a killed monitor reads");
    let partial = log.partial.clone().expect("the log is partial");
    let last = partial.last_tick.expect("it holds ticks");
    assert_eq!((last + 1) % 1000, 0, "it ends with a chunk, a second of flight each: {partial:?}");
    assert!((999..6000).contains(&last), "{partial:?}");
    assert!(partial.why.starts_with("the writer did not finish"), "{partial:?}");
    assert!(log.ledger.iter().enumerate().all(|(k, row)| row.tick == k as u64), "every tick's ledger row up to the end, in order");
    assert_eq!(log.ledger.len() as u64, last + 1);
    assert!(log.truth.iter().all(|t| t.header.tick <= last), "nothing of a later tick");
    let out = run.join("rebuilt");
    let output = kestrel(&["report", run.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let (stdout, stderr) = (String::from_utf8_lossy(&output.stdout), String::from_utf8_lossy(&output.stderr));
    assert!(output.status.success(), "report failed: {stderr}");
    assert!(stdout.contains(&format!("partial: ends at tick {last} (the writer did not finish")), "{stdout}");
    if report.monitor.is_none() {
        assert!(stdout.contains("tracking, rebuilt from flight.mcap (report.json has no monitor report)"), "{stdout}");
    }
    for plot in ["tracking", "path3d", "disturbance", "latency", "misses"] {
        assert!(out.join("plots").join(format!("{plot}.png")).exists(), "{plot}.png written");
    }
    assert!(out.join("report.html").exists(), "report.html written");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run without `report.json` — its supervisor killed mid-flight, at tick 10,000 (the monitor,
/// at most its buffers behind, has closed several one-second chunks by then) — is rebuilt from
/// its flight log alone: its configuration, seed and ticks are in the log, so `kestrel report`
/// writes the figures and the page, says that nothing was compared, and exits 0.
#[test]
fn a_run_without_report_json_is_rebuilt_from_its_flight_log_alone() {
    let dir = common::temp_dir("report-log-alone");
    let output = common::kestrel(&[
        "fly",
        "--mode",
        "lockstep",
        "--duration",
        "60",
        "--fault",
        "10s:kill:supervisor",
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    assert!(!output.status.success(), "the supervisor was killed");
    let run = std::fs::read_dir(&dir).expect("the run directory").flatten().find(|e| e.path().is_dir()).expect("a run").path();
    assert!(!run.join("report.json").exists() && run.join("flight.mcap").exists(), "{}", run.display());
    // What the killed run left in shared memory goes with `kestrel clean`.
    let _ = common::kestrel(&["clean"]);
    let output = common::kestrel(&["report", run.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{said}\n{}", String::from_utf8_lossy(&output.stderr));
    assert!(said.contains("no report.json") && said.contains("rebuilt from") && said.contains("nothing is compared"), "{said}");
    assert!(run.join("report.html").is_file() && run.join("rebuilt.json").is_file(), "the page and the figures are written");
    let rebuilt: Value = serde_json::from_str(&std::fs::read_to_string(run.join("rebuilt.json")).unwrap()).unwrap();
    assert!(rebuilt["ticks"].as_u64().is_some_and(|t| t > 0), "{rebuilt}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The report's flight-log table lists every channel of the file, each generation's commands on
/// their own topic, with the messages the file holds on it, as the `mcap` crate counts them.
#[test]
fn the_flight_log_table_counts_each_topic_as_the_file_holds_it() {
    let dir = temp_dir("topic-table");
    let run = fly_with(&dir, "lockstep", "dsmndobc", 1, &["--swap-at", "1000:pd"]);
    let (channels, messages) = read_with_mcap(&run.join("flight.mcap"));
    assert!(channels.iter().any(|t| t == "/command/2"), "the swap's generation has its topic: {channels:?}");
    let output = kestrel(&["report", run.to_str().unwrap(), "--out", dir.join("report").to_str().unwrap()]);
    assert!(output.status.success(), "report failed: {}", String::from_utf8_lossy(&output.stderr));
    let text = String::from_utf8_lossy(&output.stdout);
    let lines: Vec<&str> = text.lines().collect();
    let start = lines.iter().position(|l| l.starts_with("flight log (flight.mcap)")).expect("the flight-log table");
    let rows: BTreeMap<String, u64> = lines[start + 1..]
        .iter()
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| {
            let cells: Vec<&str> = l.split_whitespace().collect();
            Some((cells.first()?.to_string(), cells.get(1)?.parse().ok()?))
        })
        .collect();
    let expected: BTreeMap<String, u64> = channels.iter().map(|t| (t.clone(), messages.get(t).map_or(0, |m| m.len() as u64))).collect();
    assert_eq!(rows, expected, "every topic, counted as the file holds it:\n{text}");
    for topic in [graph::flight_log::TRAIL_TOPIC, graph::flight_log::REFERENCE_PATH_TOPIC] {
        assert!(rows.get(topic).is_some_and(|&n| n > 0), "the 3D panel's {topic} counted:\n{text}");
    }
    // The wall-clock start is in the log's flight record: after the run id's seconds were taken.
    let log = graph::flight_log::read(&run.join("flight.mcap")).expect("the log reads");
    let info = graph::flight_log::FlightInfo::of(&log).expect("a flight record").expect("one");
    let started_s = info.started_unix_ns.expect("the wall-clock start") / 1_000_000_000;
    let named_s: u64 = info.run_id.split('-').next().and_then(|s| s.parse().ok()).expect("a run id of seconds");
    assert!((named_s..named_s + 60).contains(&started_s), "started at {started_s} s, run {}", info.run_id);
    let _ = std::fs::remove_dir_all(&dir);
}
