//! `kestrel bench --remote`: the graph's end to end across two hosts against the network floor
//! over the same link, at 0, 0.2 and 1 ms of added delay each way (docs/architecture.md §13).
//!
//! The two hosts are two network namespaces of this machine joined by a veth pair
//! ([`crate::hosts`]; root is needed), the second with a shared memory of its own; the delay is
//! a user-space relay on the second host ([`crate::hosts::Relay`]). For each delay:
//!
//! 1. a **probe**: 200 floor round trips at 100 Hz. The graph flies at the highest of `--rate`,
//!    `--rate`/2, /4, /5 and /10 whose budget (0.8 of the period) is at least 4/3 of the probe's
//!    p99 round trip: what the budget allows for the link, measured rather than assumed;
//! 2. the **network floor**, the first half: `kestrel link ping` on the plant's host and `kestrel
//!    link pong` on the other ([`link::floor`]), at that rate, `--duration`/2 seconds, with
//!    messages the size of an estimate out and a command back, placed as the plant and the
//!    controller are;
//! 3. the **graph**: a realtime `s1` flight of `--duration` seconds at that rate with the
//!    controller on the other host (`kestrel fly --listen ... --remote controller` and `kestrel
//!    join`, the commands a user runs), the plant holding the last command through misses as in
//!    the local bench (it measures the loop, not the failover);
//! 4. the floor's second half, so that a drift of the host lands on both sides of the ratio.
//!
//! The ratios are the graph's end to end (the plant's publish of sensors to its receive of the
//! command: a hop on the plant's host, the observer, two crossings of the link and the
//! controller) over the floor's round trip (two crossings). It writes `remote.json` (a
//! [`RemoteBenchReport`], read back with the same type) and `remote.txt`, and asserts no timing.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use runtime::ledger::{read_log, Percentiles, Stage};
use runtime::pipeline::budget_ns;
use runtime::placement::{Environment, GraphPlacement};
use serde::{Deserialize, Serialize};

use crate::bench::{PercentilesUs, Ratios};
use crate::flight::FlightReport;
use crate::hosts::{Hosts, A_ADDRESS};
use crate::join::{PingSummary, FLOOR_TAG};
use crate::table::Table;

/// The delays added to each direction of the link, ms.
pub const ADDED_DELAYS_MS: [f64; 3] = [0.0, 0.2, 1.0];

/// The probe's round trips and rate.
const PROBE_COUNT: u64 = 200;
const PROBE_RATE_HZ: f64 = 100.0;

/// The divisors of `--rate` the graph may fly at, fastest first.
const RATE_DIVISORS: [u32; 5] = [1, 2, 4, 5, 10];

/// The first port the measurements listen on (each its own: a closed session's sockets may
/// linger), and the first of the relays'.
const FIRST_PORT: u16 = 7600;
const FIRST_RELAY_PORT: u16 = 7700;

/// How long a measurement may take beyond its own length before the bench gives up on it.
const GRACE: Duration = Duration::from_secs(90);

/// What `kestrel bench --remote` wrote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteBenchReport {
    /// The command, as it can be run again.
    pub command: String,
    /// When it started, seconds since the epoch.
    pub started_unix_s: u64,
    /// Seconds of each graph flight and of each floor (in two halves around the flight).
    pub duration_s: f64,
    /// The rate asked for, Hz (each delay's own is in its report).
    pub rate_hz: u32,
    /// Where the plant's, the observer's and the controller's processes ran, as asked.
    pub placement: GraphPlacement,
    /// The machine both hosts are on.
    pub environment: Environment,
    /// One per added delay, in order.
    pub delays: Vec<DelayReport>,
}

/// Everything measured at one added delay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DelayReport {
    /// Added to each direction of the link, ms.
    pub added_delay_ms: f64,
    /// The probe's p99 round trip, µs.
    pub probe_round_trip_p99_us: f64,
    /// The rate the floor and the graph ran at, Hz, and its budget, µs.
    pub rate_hz: u32,
    pub budget_us: f64,
    /// The budget holds the probe's p99 with a quarter to spare; false: no rate's did, and the
    /// slowest allowed was flown.
    #[serde(default = "holds")]
    pub budget_holds_probe: bool,
    /// The network floor's round trip, both halves.
    pub floor_round_trip: PercentilesUs,
    /// Pings whose pong never came (within a second).
    pub floor_lost: u64,
    /// The graph across hosts.
    pub graph: RemoteGraphReport,
    /// The graph's end to end over the floor's round trip.
    pub ratios: Ratios,
}

/// The graph flight's side of a delay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteGraphReport {
    /// The run's id (its records stay in `--out`).
    pub run_id: String,
    /// How it ended.
    pub outcome: String,
    /// Ticks the plant flew, and the misses among them.
    pub ticks: u64,
    pub misses: u64,
    /// The plant's publish of sensors to its receive of the command.
    pub end_to_end: PercentilesUs,
    /// The crossings of the link as the deadline ledger shows them (the remote stamps carried on
    /// the plant's clock, each within the clock offset's bound).
    pub hop_observer_to_controller: PercentilesUs,
    pub hop_controller_to_plant: PercentilesUs,
    /// The controller's own work.
    pub stage_controller: PercentilesUs,
    /// The host the controller ran on, and its clock against the plant's: offset ± bound, µs.
    pub controller_host: String,
    pub clock_offset_us: Option<f64>,
    pub clock_bound_us: Option<f64>,
}

/// `kestrel bench --remote`'s plan, every value checked.
struct Plan {
    duration: f64,
    rate: u32,
    placement: GraphPlacement,
    priority: Option<String>,
    out: PathBuf,
    exe: PathBuf,
}

fn us(ns: u64) -> f64 {
    (ns as f64 / 10.0).round() / 100.0
}

fn holds() -> bool {
    true
}

/// The rates `--rate` allows, fastest first: its whole divisors, none below what a flight can
/// fly.
fn allowed_rates(rate: u32) -> impl Iterator<Item = u32> {
    RATE_DIVISORS.iter().filter(move |d| rate.is_multiple_of(**d)).map(move |d| rate / d).filter(|r| *r >= crate::bench::SLOWEST_RATE_HZ)
}

/// The slowest of the rates `--rate` allows: its tenth at most, never below what a flight can fly.
fn slowest_rate(rate: u32) -> u32 {
    allowed_rates(rate).min().unwrap_or(rate)
}

/// The highest of the rates `--rate` allows whose budget holds `round_trip_p99_ns` with a
/// quarter to spare, or None if none does.
fn rate_for(rate: u32, round_trip_p99_ns: u64) -> Option<u32> {
    allowed_rates(rate).find(|r| budget_ns(1_000_000_000 / u64::from(*r)) * 3 >= round_trip_p99_ns * 4)
}

/// Wait for `child` at most `limit`; killed (its group) past it.
fn wait_for(child: &mut Child, limit: Duration, what: &str) -> anyhow::Result<std::process::ExitStatus> {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().with_context(|| format!("cannot wait for the {what}"))? {
            return Ok(status);
        }
        if started.elapsed() > limit {
            // SAFETY: kill with a process group id and a valid signal.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
            let _ = child.wait();
            bail!("the {what} did not end within {} s: killed", limit.as_secs());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn read_all(pipe: Option<impl std::io::Read>) -> String {
    let mut text = String::new();
    if let Some(mut pipe) = pipe {
        let _ = pipe.read_to_string(&mut text);
    }
    text
}

/// Where the other host connects for port `port` with `delay` added: the relay, or the plant's
/// host itself.
struct Route {
    listen: String,
    connect: String,
    _relay: Option<crate::hosts::Relay>,
}

fn route(hosts: &Hosts, index: u16, delay: Duration) -> anyhow::Result<Route> {
    let port = FIRST_PORT + index;
    let listen = format!("tcp/{A_ADDRESS}:{port}");
    if delay.is_zero() {
        return Ok(Route { connect: listen.clone(), listen, _relay: None });
    }
    let relay_port = FIRST_RELAY_PORT + index;
    let relay = hosts.delayed_relay(relay_port, format!("{A_ADDRESS}:{port}").parse()?, delay)?;
    Ok(Route { listen, connect: format!("tcp/127.0.0.1:{relay_port}"), _relay: Some(relay) })
}

/// One run of the floor: `count` round trips at `rate_hz`, their histogram log in `log`.
fn floor(plan: &Plan, hosts: &Hosts, route: &Route, rate_hz: f64, count: u64, log: &Path) -> anyhow::Result<PingSummary> {
    let mut pong = hosts.on_b(&plan.exe.display().to_string());
    pong.args(["link", "pong", "--connect", &route.connect, "--placement", &plan.placement.controller.to_arg()]);
    let mut pong = hosts.spawn(&mut pong, Stdio::null(), Stdio::piped())?;
    let mut ping = hosts.on_a(&plan.exe.display().to_string());
    ping.args(["link", "ping", "--listen", &route.listen, "--rate", &rate_hz.to_string(), "--count", &count.to_string()]);
    ping.args(["--placement", &plan.placement.plant.to_arg(), "--out", &log.display().to_string()]);
    let mut ping = hosts.spawn(&mut ping, Stdio::piped(), Stdio::piped())?;
    let limit = Duration::from_secs_f64(count as f64 / rate_hz) + GRACE;
    let status = wait_for(&mut ping, limit, "floor's pinger")?;
    let (said, complained) = (read_all(ping.stdout.take()), read_all(ping.stderr.take()));
    let pong_status = wait_for(&mut pong, GRACE, "floor's ponger");
    if !status.success() {
        bail!("the floor's pinger failed ({status}): {} {}", complained.trim(), read_all(pong.stderr.take()).trim());
    }
    if !pong_status?.success() {
        bail!("the floor's ponger failed: {}", read_all(pong.stderr.take()).trim());
    }
    serde_json::from_str(said.trim()).with_context(|| format!("the floor's pinger said {said:?}"))
}

/// The round trips a floor's log holds.
fn floor_histogram(log: &Path) -> anyhow::Result<hdrhistogram::Histogram<u64>> {
    read_log(log)?
        .into_iter()
        .find(|(tag, _)| tag == FLOOR_TAG)
        .map(|(_, h)| h)
        .ok_or_else(|| anyhow!("{} has no {FLOOR_TAG}", log.display()))
}

/// The graph's flight across the hosts at `rate` Hz.
fn graph(plan: &Plan, hosts: &Hosts, route: &Route, rate: u32, dir: &Path) -> anyhow::Result<(FlightReport, PathBuf)> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let config = dir.join("config.toml");
    // The plant's step is the period; the plant holds the last command through misses (at most
    // 1000 in a row), as the local bench's graph does.
    std::fs::write(&config, format!("[plant]\ndt = {}\n\n[failover]\nmisses = 1000\n", 1.0 / f64::from(rate)))
        .with_context(|| format!("cannot write {}", config.display()))?;
    let exe = plan.exe.display().to_string();
    let mut join = hosts.on_b(&exe);
    join.args(["join", "--connect", &route.connect, "--role", "controller", "--join-timeout", "60"]);
    join.args(["--placement", &plan.placement.controller.to_arg()]);
    let mut join = hosts.spawn(&mut join, Stdio::piped(), Stdio::piped())?;
    let mut fly = hosts.on_a(&exe);
    let duration = plan.duration.to_string();
    fly.args(["fly", "--scenario", "s1", "--wind", "20", "--controller", "dsmndobc", "--mode", "realtime", "--duration", &duration]);
    fly.args(["--listen", &route.listen, "--remote", "controller", "--join-timeout", "60"]);
    fly.arg("--config").arg(&config).arg("--run-dir").arg(dir);
    if let Some(priority) = &plan.priority {
        fly.args(["--priority", priority]);
    }
    let mut fly = hosts.spawn(&mut fly, Stdio::piped(), Stdio::piped())?;
    let status = wait_for(&mut fly, Duration::from_secs_f64(plan.duration) + GRACE, "flight");
    let (said, complained) = (read_all(fly.stdout.take()), read_all(fly.stderr.take()));
    let join_status = wait_for(&mut join, GRACE, "kestrel join");
    let joined = format!("{} {}", read_all(join.stdout.take()).trim(), read_all(join.stderr.take()).trim());
    let status = status.with_context(|| format!("kestrel join said: {joined}"))?;
    let run_id =
        said.lines().next().and_then(|l| l.strip_prefix("run ")).and_then(|l| l.split(':').next()).ok_or_else(|| {
            anyhow!("the flight ({status}) named no run: {} {}; kestrel join said: {joined}", said.trim(), complained.trim())
        })?;
    let run_directory = dir.join(run_id);
    let report = FlightReport::read(&run_directory.join("report.json"))
        .with_context(|| format!("the flight ({status}) wrote no report: {}; kestrel join said: {joined}", complained.trim()))?;
    if !join_status?.success() {
        note!("kestrel bench: kestrel join ended with a failure at run {run_id}: {joined}");
    }
    Ok((report, run_directory))
}

fn graph_report(report: &FlightReport, run_directory: &Path) -> anyhow::Result<(RemoteGraphReport, Percentiles)> {
    let text = run_directory.join("report.txt");
    let plant = report.plant.as_ref().ok_or_else(|| anyhow!("the flight's plant gave no report: see {}", text.display()))?;
    let ledger = read_log(&run_directory.join("histograms.hlog"))?;
    let of = |stage: Stage| -> anyhow::Result<Percentiles> {
        ledger
            .iter()
            .find(|(tag, _)| tag == stage.name())
            .map(|(_, h)| Percentiles::of(h))
            .ok_or_else(|| anyhow!("{} has no {}", run_directory.join("histograms.hlog").display(), stage.name()))
    };
    let controller = report.placement.get("controller");
    let clock = controller.and_then(|g| g.clock);
    let end_to_end = of(Stage::EndToEnd)?;
    Ok((
        RemoteGraphReport {
            run_id: report.run_id.clone(),
            outcome: format!("{:?}", report.outcome).to_lowercase(),
            ticks: plant.ticks,
            misses: plant.misses,
            end_to_end: PercentilesUs::of(&end_to_end),
            hop_observer_to_controller: PercentilesUs::of(&of(Stage::HopObserverToController)?),
            hop_controller_to_plant: PercentilesUs::of(&of(Stage::HopControllerToPlant)?),
            stage_controller: PercentilesUs::of(&of(Stage::StageController)?),
            controller_host: controller.map(|g| g.host.clone()).unwrap_or_default(),
            clock_offset_us: clock.map(|c| c.offset_ns as f64 / 1000.0),
            clock_bound_us: clock.map(|c| c.bound_ns as f64 / 1000.0),
        },
        end_to_end,
    ))
}

fn measure_delay(plan: &Plan, hosts: &Hosts, index: u16, delay_ms: f64) -> anyhow::Result<DelayReport> {
    let delay = Duration::from_secs_f64(delay_ms / 1000.0);
    let dir = plan.out.join(format!("delay-{delay_ms}ms"));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // Each measurement its own port: 4 per delay.
    let probe_route = route(hosts, index * 4, delay)?;
    let probe_log = dir.join("probe.hlog");
    floor(plan, hosts, &probe_route, PROBE_RATE_HZ, PROBE_COUNT, &probe_log)?;
    let probe_p99 = Percentiles::of(&floor_histogram(&probe_log)?).p99;
    // A probe slower than every budget (a host burst in its 200 pings, or a link too slow) does
    // not end the bench and lose the delays measured before it: this delay flies at the slowest
    // rate allowed, said so here and in `budget_holds_probe`, and its misses count.
    let (rate, budget_holds_probe) = match rate_for(plan.rate, probe_p99) {
        Some(rate) => (rate, true),
        None => (slowest_rate(plan.rate), false),
    };
    let budget = us(budget_ns(1_000_000_000 / u64::from(rate)));
    if budget_holds_probe {
        say!("  {delay_ms} ms added each way: probe p99 round trip {} µs, so {rate} Hz (budget {budget} µs)", us(probe_p99));
    } else {
        say!(
            "  {delay_ms} ms added each way: probe p99 round trip {} µs, more than any budget down to a tenth of --rate {} holds with a quarter to spare: {rate} Hz anyway (budget {budget} µs), expect misses",
            us(probe_p99),
            plan.rate
        );
    }
    let half = ((plan.duration / 2.0) * f64::from(rate)).round().max(1.0) as u64;
    let (before, after) = (dir.join("floor-before.hlog"), dir.join("floor-after.hlog"));
    let first = floor(plan, hosts, &route(hosts, index * 4 + 1, delay)?, f64::from(rate), half, &before)?;
    let (report, run_directory) = graph(plan, hosts, &route(hosts, index * 4 + 2, delay)?, rate, &dir)?;
    let second = floor(plan, hosts, &route(hosts, index * 4 + 3, delay)?, f64::from(rate), half, &after)?;
    let mut round_trip = floor_histogram(&before)?;
    round_trip.add(floor_histogram(&after)?).map_err(|e| anyhow!("the floor's two halves do not add: {e:?}"))?;
    let floor_percentiles = Percentiles::of(&round_trip);
    let (graph, end_to_end) = graph_report(&report, &run_directory)?;
    Ok(DelayReport {
        added_delay_ms: delay_ms,
        probe_round_trip_p99_us: us(probe_p99),
        rate_hz: rate,
        budget_us: budget,
        budget_holds_probe,
        floor_round_trip: PercentilesUs::of(&floor_percentiles),
        floor_lost: first.lost + second.lost,
        graph,
        ratios: Ratios::of(&end_to_end, &floor_percentiles),
    })
}

fn ratio_text(ratio: Option<f64>) -> String {
    ratio.map_or_else(|| "-".into(), |r| format!("{r:.2}"))
}

/// `remote.txt`: one table of the ratios, one of the graph's hops.
pub fn render(bench: &RemoteBenchReport) -> String {
    let mut ratios = Table::new(
        "added delay each way",
        &["rate Hz", "budget µs", "floor p50 µs", "floor p99 µs", "graph e2e p50 µs", "graph e2e p99 µs", "p50 ratio", "p99 ratio"],
    );
    let mut hops = Table::new(
        "added delay each way",
        &[
            "ticks",
            "misses",
            "outcome",
            "observer→controller p50 µs",
            "controller p50 µs",
            "controller→plant p50 µs",
            "clock offset ± bound µs",
        ],
    );
    for d in &bench.delays {
        let name = format!("{} ms", d.added_delay_ms);
        ratios.row(vec![
            name.clone(),
            d.rate_hz.to_string(),
            format!("{:.0}", d.budget_us),
            format!("{:.1}", d.floor_round_trip.p50),
            format!("{:.1}", d.floor_round_trip.p99),
            format!("{:.1}", d.graph.end_to_end.p50),
            format!("{:.1}", d.graph.end_to_end.p99),
            ratio_text(d.ratios.p50),
            ratio_text(d.ratios.p99),
        ]);
        let clock = match (d.graph.clock_offset_us, d.graph.clock_bound_us) {
            (Some(offset), Some(bound)) => format!("{offset:.1} ± {bound:.1}"),
            _ => "-".into(),
        };
        hops.row(vec![
            name,
            d.graph.ticks.to_string(),
            d.graph.misses.to_string(),
            d.graph.outcome.clone(),
            format!("{:.1}", d.graph.hop_observer_to_controller.p50),
            format!("{:.1}", d.graph.stage_controller.p50),
            format!("{:.1}", d.graph.hop_controller_to_plant.p50),
            clock,
        ]);
    }
    ratios.note =
        Some("ratio: the graph's end to end (sensors published to the command received, at the plant) over the floor's round trip".into());
    format!(
        "kestrel bench --remote: the graph across two hosts against the network floor ({})\n\n{}\n{}",
        bench.command,
        ratios.to_text(),
        hops.to_text()
    )
}

/// Run `kestrel bench --remote` (the CLI sends `kestrel bench` here when `--remote` is given).
pub fn run(args: &crate::bench::BenchArgs) -> anyhow::Result<()> {
    let (duration, rate, priority, out) = (args.duration, args.rate, args.priority.as_deref(), args.out.as_path());
    let command = format!(
        "kestrel bench --remote --duration {duration} --rate {rate}{} --out {}",
        priority.map_or_else(String::new, |p| format!(" --priority {p}")),
        out.display()
    );
    crate::bench::check_duration_and_rate(duration, rate)?;
    let mut placement = GraphPlacement::default();
    if let Some(priority) = priority {
        placement.with_priority(priority)?;
    }
    let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
    let plan = Plan { duration, rate, placement, priority: priority.map(str::to_string), out: out.to_path_buf(), exe };
    let hosts = Hosts::new("kestrel bench --remote")?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create --out directory {}", out.display()))?;
    let environment = Environment::capture();
    let started_unix_s = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    say!(
        "kestrel bench --remote: two hosts ({} and {}), at {} ms added each way, {duration} s of graph and floor each, into {}",
        crate::hosts::A_NAME,
        crate::hosts::B_NAME,
        ADDED_DELAYS_MS.map(|d| d.to_string()).join(", "),
        out.display()
    );
    let mut delays = Vec::new();
    for (index, delay_ms) in ADDED_DELAYS_MS.into_iter().enumerate() {
        // A measurement that fails is a failure of the bench (exit 1), not bad input.
        let measured = measure_delay(&plan, &hosts, index as u16, delay_ms)
            .with_context(|| format!("at {delay_ms} ms added each way"))
            .map_err(|e| crate::exit::with_exit(e, crate::exit::Exit::Failed))?;
        delays.push(measured);
    }
    drop(hosts);
    let bench =
        RemoteBenchReport { command, started_unix_s, duration_s: duration, rate_hz: rate, placement: plan.placement, environment, delays };
    let json_path = out.join("remote.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&bench)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    // What the text shows is what the file holds.
    let read: RemoteBenchReport = serde_json::from_str(&std::fs::read_to_string(&json_path)?)
        .with_context(|| format!("{} does not read back as a remote bench report", json_path.display()))?;
    if read != bench {
        bail!("{} does not read back as it was written", json_path.display());
    }
    let text = render(&read);
    std::fs::write(out.join("remote.txt"), &text).with_context(|| format!("cannot write {}", out.join("remote.txt").display()))?;
    say_text!("{text}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The published remote.json files read back with the type that wrote them, and render as
    /// tables, not JSON.
    #[test]
    fn the_published_remote_reports_read_back_and_render() {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/benchmarks/2026-12-22-remote");
        let mut rendered = 0;
        for run in ["run-1", "run-2"] {
            let path = docs.join(run).join("remote.json");
            let report: RemoteBenchReport =
                serde_json::from_str(&std::fs::read_to_string(&path).expect("published")).expect("a remote bench report");
            assert_eq!(report.delays.len(), ADDED_DELAYS_MS.len(), "{}", path.display());
            let text = render(&report);
            assert!(!text.contains('{') && !text.contains("\":"), "{text}");
            assert!(text.contains("p99 ratio") && text.contains("1 ms"), "{text}");
            rendered += 1;
        }
        assert_eq!(rendered, 2);
    }

    #[test]
    fn the_rate_is_the_fastest_whose_budget_holds_the_round_trip_with_a_quarter_to_spare() {
        // 1 kHz: budget 800 µs, which holds up to 600 µs.
        assert_eq!(rate_for(1000, 600_000), Some(1000));
        assert_eq!(rate_for(1000, 600_001), Some(500));
        // 2.5 ms: 250 Hz (3.2 ms, holds 2.4 ms).
        assert_eq!(rate_for(1000, 2_500_000), Some(200));
        assert_eq!(rate_for(1000, 2_400_000), Some(250));
        // Not even 100 Hz (8 ms, holds 6 ms).
        assert_eq!(rate_for(1000, 6_000_001), None);
        // Only whole divisors of the rate: 999 Hz has none of 2, 4, 5 or 10.
        assert_eq!(rate_for(999, 700_000), None);
        // None slower than a flight can fly (50 Hz): from 100 Hz, 50 but not 25, 20 or 10.
        assert_eq!(rate_for(100, 11_000_000), Some(50));
        assert_eq!(rate_for(100, 13_000_000), None);
    }

    #[test]
    fn where_no_budget_holds_the_slowest_allowed_rate_is_flown() {
        assert_eq!(slowest_rate(1000), 100);
        assert_eq!(slowest_rate(100), 50);
        // 999 Hz has no divisor but itself.
        assert_eq!(slowest_rate(999), 999);
    }
}
