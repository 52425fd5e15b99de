//! `kestrel bench`: Kestrel's loop against the machine's own floor, in one run (ARCHITECTURE 4;
//! IceoryxNotes "Latency by waiting strategy", "The clock").
//!
//! For each waiting strategy and placement asked for, three measurements of `--duration`
//! seconds each, one after the other, with the same placement and priority:
//!
//! 1. the **timer floor**: a bare periodic `clock_nanosleep` loop on the plant's core and
//!    priority (`kestrel bench-role timer`), its wake-up lateness;
//! 2. the **transport floor**: a bare three-hop ping-pong over iceoryx2 between three processes
//!    placed as plant, observer and controller, with the graph's messages and waiting strategy
//!    (`kestrel bench-role transport-*`, a namespace of its own, removed afterwards);
//! 3. the **graph**: a realtime `s1` flight, `kestrel fly` as a subprocess with its own run
//!    directory, whose `report.json` and `histograms.hlog` give every figure of the deadline
//!    ledger.
//!
//! It writes `bench.json`, `bench.txt`, one HdrHistogram interval log per strategy (floors and
//! graph, ns) and PNG percentile plots, then checks that what it wrote is complete. It asserts no
//! timing: the targets are evaluated and reported, never enforced.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use base64::Engine;
use clap::Args;
use crossbeam_channel::Receiver as LineReceiver;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use runtime::ipc::{Namespace, WaitStrategy};
use runtime::placement::{self, available_cores, Environment, GraphPlacement, Priority, Role, RolePlacement};
use runtime::Config;
use serde_json::{json, Value};

use crate::plots::{percentile_plot, percentile_points, PercentileSeries};

#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// Seconds of each measurement (timer floor, transport floor, graph) per strategy; 2 is
    /// the smoke mode CI runs.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// Ticks per second of the plant, the timer floor and the transport floor.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Comma-separated strategies: default, busy, cross-core, dma-latency.
    #[arg(long, default_value = "default,busy,cross-core,dma-latency")]
    pub strategies: String,
    /// none, or cpu: a bounded CPU load (50 % duty) on the core the graph does not use.
    #[arg(long, default_value = "none")]
    pub load: String,
    /// The directory bench.json, the histogram logs, the plots and the flights go to.
    #[arg(long, default_value = "bench")]
    pub out: PathBuf,
}

/// A waiting strategy and placement to measure (ARCHITECTURE 4: "other placements and waiting
/// strategies ... are options, measured by `kestrel bench`").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StrategyKind {
    /// Event-driven hand-offs on one core under SCHED_FIFO 80/79/78, memory locked: the
    /// runtime's default.
    Default,
    /// Busy polling (poll and yield) on the same core, under the normal scheduler, memory locked.
    Busy,
    /// Event-driven, the plant on the first core, observer and controller on the second.
    CrossCore,
    /// The default, with `/dev/cpu_dma_latency` held at 0 by the bench for all three measurements.
    DmaLatency,
}

impl StrategyKind {
    const ALL: [StrategyKind; 4] = [StrategyKind::Default, StrategyKind::Busy, StrategyKind::CrossCore, StrategyKind::DmaLatency];
    const ALLOWED: &'static str = "comma-separated strategies, each once, from default, busy, cross-core, dma-latency";

    fn name(self) -> &'static str {
        match self {
            StrategyKind::Default => "default",
            StrategyKind::Busy => "busy",
            StrategyKind::CrossCore => "cross-core",
            StrategyKind::DmaLatency => "dma-latency",
        }
    }

    /// One letter, for the transport floor's run id.
    fn short_name(self) -> char {
        match self {
            StrategyKind::Default => 'd',
            StrategyKind::Busy => 'b',
            StrategyKind::CrossCore => 'x',
            StrategyKind::DmaLatency => 'l',
        }
    }

    fn description(self) -> &'static str {
        match self {
            StrategyKind::Default => "event-driven, plant/observer/controller on one core, SCHED_FIFO 80/79/78, memory locked",
            StrategyKind::Busy => "busy polling (poll and yield), same core, normal scheduler, memory locked",
            StrategyKind::CrossCore => "event-driven, plant on one core, observer and controller on the other, SCHED_FIFO",
            StrategyKind::DmaLatency => "the default, with /dev/cpu_dma_latency held at 0 µs",
        }
    }

    fn wait(self) -> WaitStrategy {
        match self {
            StrategyKind::Busy => WaitStrategy::Busy,
            _ => WaitStrategy::Event,
        }
    }

    /// The `kestrel fly --placement` and `--priority` of this strategy on a machine whose
    /// usable cores are `cores` (None: the graph's default).
    fn fly_flags(self, cores: &[usize]) -> (Option<String>, Option<String>) {
        match self {
            StrategyKind::Default | StrategyKind::DmaLatency => (None, None),
            // Everyone under the normal scheduler (a SCHED_FIFO spinner yields only to its own
            // priority, and the kernel throttles it), the pipeline's memory still locked.
            StrategyKind::Busy => (None, Some("none,lock=on".into())),
            StrategyKind::CrossCore => {
                let (first, second) = (cores[0], cores[1]);
                (Some(format!("plant={first},observer={second},controller={second}")), None)
            }
        }
    }
}

/// Every flag checked before anything starts: one message naming the flag, the value and what
/// is allowed.
struct Plan {
    duration: f64,
    rate: u32,
    ticks: u64,
    strategies: Vec<(StrategyKind, GraphPlacement, Option<String>, Option<String>)>,
    load: bool,
    cores: Vec<usize>,
    out: PathBuf,
}

fn plan(args: &BenchArgs) -> anyhow::Result<Plan> {
    if !(args.duration.is_finite() && args.duration >= 1.0 && args.duration <= 3600.0) {
        bail!("--duration {} is not allowed: expected seconds from 1 to 3600 (2 is the smoke mode)", args.duration);
    }
    if !(10..=10_000).contains(&args.rate) {
        bail!("--rate {} is not allowed: expected ticks per second from 10 to 10000", args.rate);
    }
    let load = match args.load.as_str() {
        "none" => false,
        "cpu" => true,
        other => bail!("--load {other:?} is not allowed: expected none or cpu"),
    };
    let cores = available_cores();
    let mut kinds = Vec::new();
    for item in args.strategies.split(',') {
        let kind = StrategyKind::ALL
            .into_iter()
            .find(|k| k.name() == item.trim())
            .ok_or_else(|| anyhow!("--strategies {:?}: `{}` is not a strategy; expected {}", args.strategies, item.trim(), StrategyKind::ALLOWED))?;
        if kinds.contains(&kind) {
            bail!("--strategies {:?}: `{}` is given twice; expected {}", args.strategies, kind.name(), StrategyKind::ALLOWED);
        }
        kinds.push(kind);
    }
    let second_core_needed = kinds.contains(&StrategyKind::CrossCore) || load;
    if second_core_needed && cores.len() < 2 {
        bail!(
            "--strategies cross-core and --load cpu need two cores; this process may use [{}]",
            cores.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let mut strategies = Vec::new();
    for kind in kinds {
        let (placement, priority) = kind.fly_flags(&cores);
        let mut graph = GraphPlacement::default();
        if let Some(spec) = &placement {
            graph.with_placement(spec)?;
        }
        if let Some(spec) = &priority {
            graph.with_priority(spec)?;
        }
        strategies.push((kind, graph, placement, priority));
    }
    let ticks = (args.duration * f64::from(args.rate)).round() as u64;
    Ok(Plan { duration: args.duration, rate: args.rate, ticks, strategies, load, cores, out: args.out.clone() })
}

// ---------------------------------------------------------------------------------------------
// Child processes
// ---------------------------------------------------------------------------------------------

/// A `kestrel bench-role` process: its stdout lines arrive on a channel, so that a silent child
/// cannot hang the bench.
struct RoleProcess {
    name: String,
    child: Child,
    lines: LineReceiver<String>,
    granted: Value,
}

impl RoleProcess {
    fn start(name: &str, args: &[String]) -> anyhow::Result<RoleProcess> {
        let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
        let mut child = Command::new(exe)
            .arg("bench-role")
            .args(args)
            .stdout(Stdio::piped())
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("cannot start the {name} process"))?;
        let stdout = child.stdout.take().expect("stdout is piped");
        let (sender, lines) = crossbeam_channel::unbounded();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if sender.send(line).is_err() {
                    return;
                }
            }
        });
        let mut process = RoleProcess { name: name.to_string(), child, lines, granted: Value::Null };
        match process.lines.recv_timeout(Duration::from_secs(20)) {
            Ok(line) if line.starts_with("ready") => {
                process.granted = serde_json::from_str(line["ready".len()..].trim()).unwrap_or(Value::Null);
                Ok(process)
            }
            Ok(line) => bail!("the {name} process said {line:?} before it was ready"),
            Err(_) => bail!("the {name} process did not confirm it was ready within 20 s ({:?})", process.child.try_wait()),
        }
    }

    /// Its final JSON line, once it exits successfully within `timeout`.
    fn finish(mut self, timeout: Duration) -> anyhow::Result<(Value, Value)> {
        let deadline = Instant::now() + timeout;
        let mut last = None;
        loop {
            match self.lines.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(line) => last = Some(line),
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => bail!("the {} process did not finish in time", self.name),
            }
        }
        let status = self.child.wait()?;
        if !status.success() {
            bail!("the {} process failed ({status})", self.name);
        }
        let report = last.and_then(|l| serde_json::from_str::<Value>(&l).ok()).ok_or_else(|| anyhow!("the {} process printed no report", self.name))?;
        Ok((std::mem::take(&mut self.granted), report))
    }
}

impl Drop for RoleProcess {
    fn drop(&mut self) {
        // Reap: a zombie still holds its iceoryx2 port slots (IceoryxNotes).
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
        }
        let _ = self.child.wait();
    }
}

/// Every histogram of an HdrHistogram interval log, by tag.
pub fn read_log(path: &Path) -> anyhow::Result<Vec<(String, Histogram<u64>)>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut deserializer = Deserializer::new();
    let mut out = Vec::new();
    for entry in IntervalLogIterator::new(&bytes) {
        if let LogEntry::Interval(interval) = entry.map_err(|e| anyhow!("{}: {e:?}", path.display()))? {
            let tag = interval.tag().map(|t| t.as_str().to_string()).unwrap_or_default();
            let encoded = base64::engine::general_purpose::STANDARD
                .decode(interval.encoded_histogram())
                .with_context(|| format!("{}: histogram {tag} is not base64", path.display()))?;
            let histogram: Histogram<u64> = deserializer
                .deserialize(&mut std::io::Cursor::new(encoded))
                .map_err(|e| anyhow!("{}: histogram {tag}: {e:?}", path.display()))?;
            out.push((tag, histogram));
        }
    }
    Ok(out)
}

fn take(histograms: &mut Vec<(String, Histogram<u64>)>, tag: &str, path: &Path) -> anyhow::Result<Histogram<u64>> {
    let i = histograms.iter().position(|(t, _)| t == tag).ok_or_else(|| anyhow!("{} holds no histogram {tag}", path.display()))?;
    Ok(histograms.remove(i).1)
}

// ---------------------------------------------------------------------------------------------
// The three measurements
// ---------------------------------------------------------------------------------------------

fn role_args(kind: &str, placement: &RolePlacement, plan: &Plan, wait: WaitStrategy, run_id: &str, out: &Path) -> Vec<String> {
    vec![
        kind.to_string(),
        "--placement".into(),
        placement.to_arg(),
        "--rate".into(),
        plan.rate.to_string(),
        "--ticks".into(),
        plan.ticks.to_string(),
        "--run-id".into(),
        run_id.to_string(),
        "--wait".into(),
        wait.name().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]
}

/// How long a measurement of `plan.duration` may take before the bench gives up on it.
fn patience(plan: &Plan) -> Duration {
    Duration::from_secs_f64(plan.duration * 1.5 + 60.0)
}

struct TimerFloor {
    lateness: Histogram<u64>,
    granted: Value,
}

fn timer_floor(plan: &Plan, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<TimerFloor> {
    let path = dir.join("timer-floor.hlog");
    let process = RoleProcess::start("timer floor", &role_args("timer", graph.get(Role::Plant), plan, WaitStrategy::Event, "", &path))?;
    let (granted, _) = process.finish(patience(plan))?;
    let mut logs = read_log(&path)?;
    Ok(TimerFloor { lateness: take(&mut logs, "timer_floor", &path)?, granted })
}

struct TransportFloor {
    end_to_end: Histogram<u64>,
    hops: [Histogram<u64>; 3],
    wake: Histogram<u64>,
    misses: u64,
    stale_replies: u64,
    granted: Value,
    leftovers: Vec<String>,
}

fn transport_floor(plan: &Plan, kind: StrategyKind, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<TransportFloor> {
    // Short: the run id appears twice in the listener's socket path, which must fit in 108 bytes.
    let run_id = format!("b{}-{}", std::process::id(), kind.short_name());
    Namespace::cleanup(&run_id);
    let result = (|| {
        let wait = kind.wait();
        let paths = ["transport-observer.hlog", "transport-controller.hlog", "transport-plant.hlog"].map(|f| dir.join(f));
        let observer = RoleProcess::start(
            "transport observer",
            &role_args("transport-observer", graph.get(Role::Observer), plan, wait, &run_id, &paths[0]),
        )?;
        let controller = RoleProcess::start(
            "transport controller",
            &role_args("transport-controller", graph.get(Role::Controller), plan, wait, &run_id, &paths[1]),
        )?;
        let plant =
            RoleProcess::start("transport plant", &role_args("transport-plant", graph.get(Role::Plant), plan, wait, &run_id, &paths[2]))?;
        let (plant_granted, plant_report) = plant.finish(patience(plan))?;
        let (observer_granted, _) = observer.finish(Duration::from_secs(20))?;
        let (controller_granted, _) = controller.finish(Duration::from_secs(20))?;
        let mut observer_log = read_log(&paths[0])?;
        let mut controller_log = read_log(&paths[1])?;
        let mut plant_log = read_log(&paths[2])?;
        Ok::<_, anyhow::Error>(TransportFloor {
            end_to_end: take(&mut plant_log, "transport_end_to_end", &paths[2])?,
            hops: [
                take(&mut observer_log, "transport_hop_plant_to_observer", &paths[0])?,
                take(&mut controller_log, "transport_hop_observer_to_controller", &paths[1])?,
                take(&mut plant_log, "transport_hop_controller_to_plant", &paths[2])?,
            ],
            wake: take(&mut plant_log, "transport_plant_wake_lateness", &paths[2])?,
            misses: plant_report["misses"].as_u64().unwrap_or(0),
            stale_replies: plant_report["stale_replies"].as_u64().unwrap_or(0),
            granted: json!({"plant": plant_granted, "observer": observer_granted, "controller": controller_granted}),
            leftovers: Vec::new(),
        })
    })();
    Namespace::cleanup(&run_id);
    let leftovers = Namespace::leftovers(&run_id);
    let mut floor = result?;
    floor.leftovers = leftovers;
    Ok(floor)
}

/// `[failover] misses` of the bench's flights: the largest allowed.
const GRAPH_FAILOVER_MISSES: u64 = 1000;

/// Misses grouped into bursts: ticks at most `GAP` apart belong to one burst. A burst longer
/// than one tick is a stall of milliseconds, the host's signature (ARCHITECTURE 4).
fn miss_bursts(miss_ticks: &[u64]) -> Vec<Value> {
    const GAP: u64 = 20;
    let mut bursts: Vec<(u64, u64, u64)> = Vec::new();
    for &tick in miss_ticks {
        match bursts.last_mut() {
            Some((_, last, count)) if tick <= *last + GAP => {
                *last = tick;
                *count += 1;
            }
            _ => bursts.push((tick, tick, 1)),
        }
    }
    bursts.into_iter().map(|(first, last, misses)| json!({"first_tick": first, "last_tick": last, "misses": misses})).collect()
}

struct GraphRun {
    report: Value,
    ledger: Vec<(String, Histogram<u64>)>,
    run_directory: PathBuf,
}

fn graph_flight(plan: &Plan, kind: StrategyKind, placement: &Option<String>, priority: &Option<String>, dir: &Path) -> anyhow::Result<GraphRun> {
    let mut config = Config::default();
    config.runtime.wait = kind.wait();
    config.plant.dt = 1.0 / f64::from(plan.rate);
    // The bench measures the loop, not the failover: the plant holds the last command through a
    // burst of misses instead of switching to the safe command after M = 3. (The safe command
    // carries zero references, which the plant's divergence check reads as a position error of
    // the whole distance flown, and the flight ends early.) Misses are counted the same way.
    config.failover.misses = GRAPH_FAILOVER_MISSES;
    config.validate()?;
    let config_path = dir.join("graph-config.toml");
    std::fs::write(&config_path, config.to_toml()).with_context(|| format!("cannot write {}", config_path.display()))?;
    let runs = dir.join("graph");
    std::fs::create_dir_all(&runs).with_context(|| format!("cannot create {}", runs.display()))?;
    let log_path = dir.join("fly.log");
    let log = std::fs::File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
    let mut command = Command::new(exe);
    command
        .args(["fly", "--mode", "realtime", "--scenario", "s1", "--duration", &plan.duration.to_string()])
        .arg("--config")
        .arg(&config_path)
        .arg("--run-dir")
        .arg(&runs);
    if let Some(spec) = placement {
        command.args(["--placement", spec]);
    }
    if let Some(spec) = priority {
        command.args(["--priority", spec]);
    }
    let mut child = command
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("cannot start kestrel fly")?;
    let deadline = Instant::now() + patience(plan);
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!("kestrel fly did not finish in time: see {}", log_path.display());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    if !status.success() {
        let mut text = String::new();
        let _ = std::fs::File::open(&log_path).and_then(|mut f| f.read_to_string(&mut text));
        let tail: Vec<&str> = text.lines().rev().take(5).collect();
        bail!("kestrel fly failed ({status}): {}", tail.into_iter().rev().collect::<Vec<_>>().join(" / "));
    }
    let run_directory = std::fs::read_dir(&runs)?
        .flatten()
        .map(|e| e.path())
        .find(|p| p.join("report.json").is_file())
        .ok_or_else(|| anyhow!("kestrel fly left no report.json under {}", runs.display()))?;
    let report_path = run_directory.join("report.json");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&report_path)?)
        .with_context(|| format!("{} is not JSON", report_path.display()))?;
    let ledger = read_log(&run_directory.join("histograms.hlog"))?;
    Ok(GraphRun { report, ledger, run_directory })
}

// ---------------------------------------------------------------------------------------------
// Holding /dev/cpu_dma_latency, and the bounded load
// ---------------------------------------------------------------------------------------------

/// `/dev/cpu_dma_latency` held at 0 µs for as long as this lives: the kernel keeps every idle
/// CPU out of deep states while the file is open (IceoryxNotes: a cross-core hop falls to about
/// 6 µs). `granted` says what was read back, or why it was refused.
struct DmaLatencyHold {
    _file: Option<std::fs::File>,
    granted: Value,
}

impl DmaLatencyHold {
    fn hold() -> DmaLatencyHold {
        use std::io::{Seek, Write};
        let path = "/dev/cpu_dma_latency";
        let opened = std::fs::OpenOptions::new().read(true).write(true).open(path);
        let mut file = match opened {
            Ok(file) => file,
            Err(e) => return DmaLatencyHold { _file: None, granted: json!({"requested_us": 0, "refused": format!("open {path}: {e}")}) },
        };
        if let Err(e) = file.write_all(&0i32.to_ne_bytes()) {
            return DmaLatencyHold { _file: None, granted: json!({"requested_us": 0, "refused": format!("write 0 to {path}: {e}")}) };
        }
        let mut value = [0u8; 4];
        let read_back = file.rewind().and_then(|_| file.read_exact(&mut value)).map(|_| i32::from_ne_bytes(value));
        let granted = match read_back {
            Ok(us) => json!({"requested_us": 0, "read_back_us": us}),
            Err(e) => json!({"requested_us": 0, "read_back": format!("unreadable: {e}")}),
        };
        DmaLatencyHold { _file: Some(file), granted }
    }
}

/// A bounded CPU load on one core: a thread pinned there under the normal scheduler, spinning
/// 2 ms out of every 4 (50 % duty: IceoryxNotes warns that both cores spinning makes the host
/// take the CPU away for 9-15 ms).
struct CpuLoad {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

const LOAD_ON: Duration = Duration::from_millis(2);
const LOAD_OFF: Duration = Duration::from_millis(2);

impl CpuLoad {
    fn start(core: usize) -> CpuLoad {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            placement::apply(&RolePlacement { core: Some(core), priority: Priority::Normal, lock_memory: false });
            while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                let on = Instant::now();
                while on.elapsed() < LOAD_ON {
                    std::hint::spin_loop();
                }
                std::thread::sleep(LOAD_OFF);
            }
        });
        CpuLoad { stop, thread: Some(thread) }
    }
}

impl Drop for CpuLoad {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Figures
// ---------------------------------------------------------------------------------------------

fn us(ns: u64) -> f64 {
    (ns as f64 / 10.0).round() / 100.0
}

const PERCENTILES: [(&str, f64); 4] = [("p50", 0.5), ("p99", 0.99), ("p99_9", 0.999), ("p99_99", 0.9999)];

/// count, p50, p99, p99.9, p99.99 and max of a ns histogram, in µs (ARCHITECTURE 4).
fn summary(h: &Histogram<u64>) -> Value {
    let mut out = serde_json::Map::new();
    out.insert("count".into(), json!(h.len()));
    for (name, q) in PERCENTILES {
        out.insert(name.into(), json!(us(h.value_at_quantile(q))));
    }
    out.insert("max".into(), json!(us(h.max())));
    Value::Object(out)
}

/// graph / floor for each percentile and the maximum.
fn ratios(graph: &Histogram<u64>, floor: &Histogram<u64>) -> Value {
    let ratio = |a: u64, b: u64| if b == 0 { Value::Null } else { json!(((a as f64 / b as f64) * 1000.0).round() / 1000.0) };
    let mut out = serde_json::Map::new();
    for (name, q) in PERCENTILES {
        out.insert(name.into(), ratio(graph.value_at_quantile(q), floor.value_at_quantile(q)));
    }
    out.insert("max".into(), ratio(graph.max(), floor.max()));
    Value::Object(out)
}

fn per_million(count: u64, ticks: u64) -> f64 {
    if ticks == 0 {
        0.0
    } else {
        (count as f64 * 1e6 / ticks as f64 * 10.0).round() / 10.0
    }
}

/// Values of `h` above `limit_ns`.
fn count_above(h: &Histogram<u64>, limit_ns: u64) -> u64 {
    h.iter_recorded().filter(|v| v.value_iterated_to() > limit_ns).map(|v| v.count_at_value()).sum()
}

/// Everything measured for one strategy, as bench.json holds it, and its plots and log.
#[allow(clippy::too_many_arguments)]
fn strategy_json(
    plan: &Plan,
    kind: StrategyKind,
    placement: &Option<String>,
    priority: &Option<String>,
    timer: &TimerFloor,
    transport: &TransportFloor,
    graph: &GraphRun,
    dma: Option<&Value>,
) -> anyhow::Result<Value> {
    let ledger = |name: &str| graph.ledger.iter().find(|(t, _)| t == name).map(|(_, h)| h);
    let end_to_end = ledger("end_to_end").ok_or_else(|| anyhow!("the flight's histograms.hlog has no end_to_end"))?;
    let wake = ledger("plant_wake_lateness").ok_or_else(|| anyhow!("the flight's histograms.hlog has no plant_wake_lateness"))?;
    let period_ns = (1e9 / f64::from(plan.rate)).round() as u64;
    let budget_ns = runtime::clock::budget_ns(period_ns);
    let plant = &graph.report["plant"];
    let ticks = plant["ticks"].as_u64().unwrap_or(0);
    let misses = plant["misses"].as_u64().unwrap_or(0);
    let platform = plant["platform_misses"].as_u64().unwrap_or(0);
    let runtime_misses = plant["runtime_misses"].as_u64().unwrap_or(0);
    let e2e_ratio = ratios(end_to_end, &transport.end_to_end);
    let wake_ratio = ratios(wake, &timer.lateness);
    let within = |ratio: &Value, key: &str, limit: f64| ratio[key].as_f64().map(|r| r <= limit);
    let timer_beyond = count_above(&timer.lateness, budget_ns);
    let graph_beyond = count_above(wake, budget_ns);
    let miss_ticks: Vec<u64> =
        graph.report["monitor"]["miss_ticks"].as_array().map(|t| t.iter().filter_map(Value::as_u64).collect()).unwrap_or_default();
    let bursts = miss_bursts(&miss_ticks);
    let ledger_json: serde_json::Map<String, Value> = graph.ledger.iter().map(|(t, h)| (t.clone(), summary(h))).collect();

    // The per-strategy histogram log (floors and graph, ns) and plot.
    let log_name = format!("{}.hlog", kind.name());
    let mut tagged: Vec<(String, &Histogram<u64>)> = vec![
        ("timer_floor".into(), &timer.lateness),
        ("transport_end_to_end".into(), &transport.end_to_end),
        ("transport_hop_plant_to_observer".into(), &transport.hops[0]),
        ("transport_hop_observer_to_controller".into(), &transport.hops[1]),
        ("transport_hop_controller_to_plant".into(), &transport.hops[2]),
        ("transport_plant_wake_lateness".into(), &transport.wake),
    ];
    tagged.extend(graph.ledger.iter().map(|(t, h)| (format!("graph_{t}"), h)));
    let refs: Vec<(&str, &Histogram<u64>)> = tagged.iter().map(|(t, h)| (t.as_str(), *h)).collect();
    let seconds = Duration::from_secs_f64(plan.duration);
    crate::bench_role::write_log(
        &plan.out.join(&log_name),
        &format!("Kestrel bench, strategy {}: floors and graph, ns", kind.name()),
        &refs,
        seconds,
    )?;
    let plot_name = format!("{}.png", kind.name());
    percentile_plot(
        &plan.out.join(&plot_name),
        &format!("kestrel bench: {} ({})", kind.name(), kind.description()),
        &[
            PercentileSeries { label: "timer floor: wake-up lateness".into(), points: percentile_points(&timer.lateness) },
            PercentileSeries { label: "graph: plant wake-up lateness".into(), points: percentile_points(wake) },
            PercentileSeries { label: "transport floor: end to end (3 hops)".into(), points: percentile_points(&transport.end_to_end) },
            PercentileSeries { label: "graph: end to end".into(), points: percentile_points(end_to_end) },
        ],
    )?;
    Ok(json!({
        "name": kind.name(),
        "description": kind.description(),
        "wait": kind.wait().name(),
        "fly_placement": placement,
        "fly_priority": priority,
        "cpu_dma_latency": dma,
        "timer_floor": {
            "wake_lateness": summary(&timer.lateness),
            "beyond_budget": timer_beyond,
            "beyond_budget_per_million": per_million(timer_beyond, timer.lateness.len()),
            "granted": timer.granted,
        },
        "transport_floor": {
            "end_to_end": summary(&transport.end_to_end),
            "hop_plant_to_observer": summary(&transport.hops[0]),
            "hop_observer_to_controller": summary(&transport.hops[1]),
            "hop_controller_to_plant": summary(&transport.hops[2]),
            "plant_wake_lateness": summary(&transport.wake),
            "misses": transport.misses,
            "misses_per_million": per_million(transport.misses, plan.ticks),
            "stale_replies": transport.stale_replies,
            "granted": transport.granted,
            "namespace_leftovers": transport.leftovers,
        },
        "graph": {
            "run_directory": graph.run_directory.display().to_string(),
            "ticks": ticks,
            "ledger": ledger_json,
            "misses": {
                "total": misses, "platform": platform, "runtime": runtime_misses,
                "total_per_million": per_million(misses, ticks),
                "platform_per_million": per_million(platform, ticks),
                "runtime_per_million": per_million(runtime_misses, ticks),
            },
            "wake_beyond_budget": graph_beyond,
            "miss_bursts": bursts,
            "miss_bursts_per_million": per_million(bursts.len() as u64, ticks),
            "divergence": plant["divergence"],
            "failover_misses": GRAPH_FAILOVER_MISSES,
            "truth_digest": plant["truth_digest"],
            "granted": graph.report["placement"],
            "namespace_leftovers": graph.report["namespace_leftovers"],
            "deaths": graph.report["deaths"],
        },
        "ratios": {
            "end_to_end_graph_over_transport_floor": e2e_ratio,
            "plant_wake_lateness_graph_over_timer_floor": wake_ratio,
        },
        "targets": {
            "end_to_end_p50_within_1_3x_of_transport_floor": within(&e2e_ratio, "p50", 1.3),
            "end_to_end_p99_within_1_5x_of_transport_floor": within(&e2e_ratio, "p99", 1.5),
            "plant_wake_p99_within_1_2x_of_timer_floor": within(&wake_ratio, "p99", 1.2),
            "zero_runtime_misses": runtime_misses == 0,
            // A platform miss is one whose plant wake-up was already past the budget; it is
            // matched when the bare timer showed wake-ups that late too in the same run.
            "platform_misses_matched_by_timer_floor_delays": platform == 0 || timer_beyond > 0,
        },
        "histogram_log": log_name,
        "plot": plot_name,
    }))
}

/// The strategy these measurements support as the default (ARCHITECTURE 4: the default is to
/// be chosen by measurement).
///
/// Miss bursts first: the misses of one burst are not independent. One host preemption of
/// 10 ms makes about ten misses whatever the strategy, so in a 60 s run the miss count is
/// decided by which strategy's minute the host's longest stall fell into; how often the loop is
/// hit is what a strategy changes. Burst counts are Poisson: a strategy whose bursts exceed the
/// fewest by no more than two standard deviations (2 √(a + b)) is tied with it. Among the tied,
/// the current default stays unless it is not among them (a change of default needs evidence);
/// otherwise the lowest graph end-to-end p99 wins.
fn recommend(strategies: &[Value]) -> Value {
    let ticks = |s: &Value| s["graph"]["ticks"].as_u64().unwrap_or(0).max(1) as f64;
    let bursts = |s: &Value| s["graph"]["miss_bursts"].as_array().map_or(f64::INFINITY, |b| b.len() as f64);
    let p99 = |s: &Value| s["graph"]["ledger"]["end_to_end"]["p99"].as_f64().unwrap_or(f64::INFINITY);
    let Some(reference_ticks) = strategies.iter().map(ticks).reduce(f64::max) else { return Value::Null };
    // Bursts scaled to the longest flight, so that a shorter one is not favoured.
    let scaled = |s: &Value| bursts(s) * reference_ticks / ticks(s);
    let fewest = strategies.iter().map(scaled).fold(f64::INFINITY, f64::min);
    let tied: Vec<&Value> = strategies.iter().filter(|s| scaled(s) - fewest <= 2.0 * (scaled(s) + fewest).sqrt()).collect();
    let default = tied.iter().find(|s| s["name"] == StrategyKind::Default.name());
    let best = default.copied().or_else(|| tied.iter().copied().min_by(|a, b| p99(a).total_cmp(&p99(b))));
    match best {
        Some(best) => json!({
            "strategy": best["name"],
            "rule": "fewest miss bursts (misses at most 20 ticks apart); strategies within two Poisson standard deviations of the fewest are tied; among the tied the default stays, else the lowest graph end-to-end p99",
            "tied": tied.iter().map(|s| s["name"].clone()).collect::<Vec<_>>(),
            "miss_bursts": best["graph"]["miss_bursts"].as_array().map_or(0, |b| b.len()),
            "misses_per_million": best["graph"]["misses"]["total_per_million"],
            "runtime_misses_per_million": best["graph"]["misses"]["runtime_per_million"],
            "end_to_end_p99_us": best["graph"]["ledger"]["end_to_end"]["p99"],
        }),
        None => Value::Null,
    }
}

fn row(name: &str, s: &Value) -> String {
    let f = |k: &str| s[k].as_f64().map_or("-".to_string(), |v| format!("{v:.1}"));
    format!(
        "  {name:<46}{:>9}{:>10}{:>10}{:>10}{:>10}{:>10}\n",
        s["count"].as_u64().unwrap_or(0),
        f("p50"),
        f("p99"),
        f("p99_9"),
        f("p99_99"),
        f("max")
    )
}

/// The same figures as bench.json, as a table per strategy.
fn render(bench: &Value) -> String {
    let mut out = String::new();
    let env = &bench["environment"];
    out += &format!(
        "kestrel bench: {} s per measurement at {} Hz, load {}\nmachine: {} ({} cores), kernel {}, preemption {}, HZ {}, governor {}, idle driver {}, isolated cores {}, default timer slack {} ns, sched_rt_runtime_us {}\n",
        bench["duration_s"], bench["rate_hz"], bench["load"]["kind"].as_str().unwrap_or("none"),
        env["cpu_model"].as_str().unwrap_or("?"), env["cores"], env["kernel"].as_str().unwrap_or("?"),
        env["preemption"].as_str().unwrap_or("?"), env["hz"].as_str().unwrap_or("?"), env["governor"].as_str().unwrap_or("?"),
        env["cpuidle_driver"].as_str().unwrap_or("?"), env["isolated_cores"].as_str().unwrap_or("?"),
        env["timer_slack_ns"].as_str().unwrap_or("?"), env["sched_rt_runtime_us"].as_str().unwrap_or("?"),
    );
    for s in bench["strategies"].as_array().into_iter().flatten() {
        out += &format!("\n== {} ({}), wait = {}\n", s["name"].as_str().unwrap_or("?"), s["description"].as_str().unwrap_or(""), s["wait"].as_str().unwrap_or("?"));
        if !s["cpu_dma_latency"].is_null() {
            out += &format!("  /dev/cpu_dma_latency: {}\n", s["cpu_dma_latency"]);
        }
        let granted = |g: &Value| {
            format!(
                "{} {} cores {} memory {}",
                g["policy"].as_str().unwrap_or("?"),
                g["priority"],
                g["cores"],
                if g["memory_locked"].as_bool().unwrap_or(false) { "locked" } else { "not locked" }
            )
        };
        out += &format!("  granted: timer floor {}; graph plant {}\n", granted(&s["timer_floor"]["granted"]), granted(&s["graph"]["granted"]["plant"]));
        out += &format!("  {:<46}{:>9}{:>10}{:>10}{:>10}{:>10}{:>10}\n", "distribution (µs)", "count", "p50", "p99", "p99.9", "p99.99", "max");
        out += &row("timer floor: wake-up lateness", &s["timer_floor"]["wake_lateness"]);
        out += &row("graph: plant wake-up lateness", &s["graph"]["ledger"]["plant_wake_lateness"]);
        out += &row("transport floor: end to end", &s["transport_floor"]["end_to_end"]);
        out += &row("graph: end to end", &s["graph"]["ledger"]["end_to_end"]);
        for (floor, graph) in [
            ("hop_plant_to_observer", "hop_plant_to_observer"),
            ("hop_observer_to_controller", "hop_observer_to_controller"),
            ("hop_controller_to_plant", "hop_controller_to_plant"),
        ] {
            out += &row(&format!("transport floor: {floor}"), &s["transport_floor"][floor]);
            out += &row(&format!("graph: {graph}"), &s["graph"]["ledger"][graph]);
        }
        for name in ["stage_plant", "stage_observer", "stage_controller", "data_age", "monitor_lag"] {
            out += &row(&format!("graph: {name}"), &s["graph"]["ledger"][name]);
        }
        let r = &s["ratios"];
        let fmt = |v: &Value| v.as_f64().map_or("-".into(), |x| format!("{x:.3}"));
        out += &format!(
            "  ratios graph/floor: end to end p50 {} p99 {} p99.9 {} max {}; plant wake-up p50 {} p99 {} p99.9 {} max {}\n",
            fmt(&r["end_to_end_graph_over_transport_floor"]["p50"]),
            fmt(&r["end_to_end_graph_over_transport_floor"]["p99"]),
            fmt(&r["end_to_end_graph_over_transport_floor"]["p99_9"]),
            fmt(&r["end_to_end_graph_over_transport_floor"]["max"]),
            fmt(&r["plant_wake_lateness_graph_over_timer_floor"]["p50"]),
            fmt(&r["plant_wake_lateness_graph_over_timer_floor"]["p99"]),
            fmt(&r["plant_wake_lateness_graph_over_timer_floor"]["p99_9"]),
            fmt(&r["plant_wake_lateness_graph_over_timer_floor"]["max"]),
        );
        let m = &s["graph"]["misses"];
        out += &format!(
            "  misses per million: graph {} (platform {}, runtime {}; {} of {} ticks); transport floor {}; timer floor wake-ups beyond the budget {}\n",
            m["total_per_million"], m["platform_per_million"], m["runtime_per_million"], m["total"], s["graph"]["ticks"],
            s["transport_floor"]["misses_per_million"], s["timer_floor"]["beyond_budget_per_million"],
        );
        let bursts: Vec<String> = s["graph"]["miss_bursts"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|b| format!("{}@{}", b["misses"], b["first_tick"]))
            .collect();
        out += &format!(
            "  graph miss bursts: {} ({} per million ticks; misses@first tick: {})\n",
            bursts.len(),
            s["graph"]["miss_bursts_per_million"],
            if bursts.is_empty() { "none".into() } else { bursts.join(" ") }
        );
        if !s["graph"]["divergence"].is_null() {
            out += &format!("  the flight diverged: {}\n", s["graph"]["divergence"]);
        }
        out += &format!("  targets: {}\n", s["targets"]);
    }
    out += &format!("\nthe default these measurements support: {}\n", bench["recommended_default"]);
    out
}

/// What the smoke run asserts (never a timing): every distribution has samples, every file
/// exists, no shared memory is left.
fn validate(bench: &Value, out: &Path) -> anyhow::Result<()> {
    let strategies = bench["strategies"].as_array().filter(|s| !s.is_empty()).ok_or_else(|| anyhow!("bench.json has no strategy"))?;
    for s in strategies {
        let name = s["name"].as_str().unwrap_or("?");
        let counts = [
            ("timer_floor.wake_lateness", &s["timer_floor"]["wake_lateness"]),
            ("transport_floor.end_to_end", &s["transport_floor"]["end_to_end"]),
            ("graph.ledger.end_to_end", &s["graph"]["ledger"]["end_to_end"]),
            ("graph.ledger.plant_wake_lateness", &s["graph"]["ledger"]["plant_wake_lateness"]),
        ];
        for (key, summary) in counts {
            if summary["count"].as_u64().unwrap_or(0) == 0 {
                bail!("strategy {name}: {key} has no samples");
            }
            for p in ["p50", "p99", "p99_9", "p99_99", "max"] {
                if !summary[p].is_number() {
                    bail!("strategy {name}: {key}.{p} is missing");
                }
            }
        }
        for file in [&s["histogram_log"], &s["plot"]] {
            let path = out.join(file.as_str().unwrap_or(""));
            if !path.is_file() || std::fs::metadata(&path)?.len() == 0 {
                bail!("strategy {name}: {} was not written", path.display());
            }
        }
        for leftovers in [&s["transport_floor"]["namespace_leftovers"], &s["graph"]["namespace_leftovers"]] {
            if leftovers.as_array().is_some_and(|l| !l.is_empty()) {
                bail!("strategy {name}: shared memory left in /dev/shm: {leftovers}");
            }
        }
    }
    Ok(())
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let plan = plan(&args)?;
    std::fs::create_dir_all(&plan.out).with_context(|| format!("cannot create --out directory {}", plan.out.display()))?;
    let environment = Environment::capture();
    let other_core = plan.cores.get(1).copied();
    // The bench itself is not pinned: a child inherits its parent's affinity, and `kestrel fly`
    // derives the graph's default placement from the cores it may use. It sleeps while each
    // measurement runs.
    let started = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    println!(
        "kestrel bench: {} strategies x 3 measurements of {} s at {} Hz, into {}",
        plan.strategies.len(),
        plan.duration,
        plan.rate,
        plan.out.display()
    );
    let mut strategies = Vec::new();
    for (kind, graph, placement, priority) in &plan.strategies {
        let dir = plan.out.join(kind.name());
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let _load = plan.load.then(|| other_core.map(CpuLoad::start)).flatten();
        let dma = (*kind == StrategyKind::DmaLatency).then(DmaLatencyHold::hold);
        println!("{}: timer floor", kind.name());
        let timer = timer_floor(&plan, graph, &dir)?;
        println!("{}: transport floor", kind.name());
        let transport = transport_floor(&plan, *kind, graph, &dir)?;
        println!("{}: graph (kestrel fly, realtime s1)", kind.name());
        let flight = graph_flight(&plan, *kind, placement, priority, &dir)?;
        let strategy =
            strategy_json(&plan, *kind, placement, priority, &timer, &transport, &flight, dma.as_ref().map(|d| &d.granted))?;
        drop(dma);
        strategies.push(strategy);
    }
    let recommended = recommend(&strategies);
    let bench = json!({
        "command": format!("kestrel bench --duration {} --rate {} --strategies {} --load {} --out {}", args.duration, args.rate, args.strategies, args.load, args.out.display()),
        "started_unix_s": started,
        "duration_s": plan.duration,
        "rate_hz": plan.rate,
        "ticks_per_measurement": plan.ticks,
        "budget_us": us(runtime::clock::budget_ns((1e9 / f64::from(plan.rate)).round() as u64)),
        "load": if plan.load {
            json!({"kind": "cpu", "core": other_core, "duty": LOAD_ON.as_secs_f64() / (LOAD_ON + LOAD_OFF).as_secs_f64(), "period_ms": (LOAD_ON + LOAD_OFF).as_millis() as u64})
        } else {
            json!({"kind": "none"})
        },
        "environment": environment,
        "strategies": strategies,
        "recommended_default": recommended,
    });
    let json_path = plan.out.join("bench.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&bench)? + "\n").with_context(|| format!("cannot write {}", json_path.display()))?;
    let text = render(&bench);
    std::fs::write(plan.out.join("bench.txt"), &text)?;
    // Graph end to end of every strategy against the default's floors, in one figure.
    let mut series = Vec::new();
    for s in bench["strategies"].as_array().into_iter().flatten() {
        let name = s["name"].as_str().unwrap_or("?");
        let mut logs = read_log(&plan.out.join(s["histogram_log"].as_str().unwrap_or("")))?;
        if series.is_empty() {
            let path = plan.out.join(s["histogram_log"].as_str().unwrap_or(""));
            series.push(PercentileSeries { label: format!("transport floor ({name})"), points: percentile_points(&take(&mut logs, "transport_end_to_end", &path)?) });
            series.push(PercentileSeries { label: format!("timer floor ({name})"), points: percentile_points(&take(&mut logs, "timer_floor", &path)?) });
        }
        let path = plan.out.join(s["histogram_log"].as_str().unwrap_or(""));
        series.push(PercentileSeries { label: format!("graph end to end: {name}"), points: percentile_points(&take(&mut logs, "graph_end_to_end", &path)?) });
    }
    percentile_plot(&plan.out.join("percentiles.png"), "kestrel bench: graph end to end by strategy, and the floors", &series)?;
    print!("{text}");
    validate(&bench, &plan.out)?;
    if !plan.out.join("percentiles.png").is_file() {
        bail!("percentiles.png was not written");
    }
    println!("bench directory: {}", plan.out.display());
    Ok(())
}
