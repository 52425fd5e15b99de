//! The floors' bare processes and what they measured: a `kestrel bench-role` process, started
//! and read through the runtime's non-blocking child handling; the timer floor (`kestrel
//! bench-role timer`) and the transport floor (`kestrel bench-role transport-*`, a namespace of
//! its own), each slice read back from its HdrHistogram log and merged with the others.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use hdrhistogram::Histogram;
use runtime::channel::{Namespace, WaitStrategy};
use runtime::ledger::read_log;
use runtime::placement::{Granted, GraphPlacement, Role, RolePlacement};
use runtime::role::RoleLine;
use runtime::supervise::{ChildLine, ChildProcess, Event, EventLoop};
use serde::de::DeserializeOwned;

use super::machine::{MachinePlantReport, Wake, HOP_NAMES, PAGE};
use super::plan::Plan;
use super::process::HopReport;
use super::report::TransportGranted;
use super::role::{FloorProcess, TimerReport, TransportPlantReport};

/// How long a `kestrel bench-role` process has to confirm it is ready.
pub(super) const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// A `kestrel bench-role` process, read through the runtime's non-blocking child handling, so
/// that a silent child cannot hang the bench: it prints `ready {granted}`, then `report {json}`
/// as it ends.
pub(super) struct RoleProcess {
    name: String,
    child: ChildProcess,
    events: EventLoop,
    granted: Option<Granted>,
    report: Option<String>,
    /// A line before `ready` that was not of the role protocol.
    garbage_before_ready: Option<String>,
    exited: bool,
    closed: bool,
}

impl RoleProcess {
    fn start(name: &str, kind: FloorProcess, args: &[String]) -> anyhow::Result<RoleProcess> {
        Self::start_keeping(name, kind, args, &[])
    }

    /// [`Self::start`], the process inheriting the descriptors `keep`.
    pub(super) fn start_keeping(
        name: &str,
        kind: FloorProcess,
        args: &[String],
        keep: &[std::os::fd::RawFd],
    ) -> anyhow::Result<RoleProcess> {
        let exe = std::env::current_exe().context("cannot find the kestrel executable")?;
        let mut command = Command::new(exe);
        command.arg("bench-role").arg(kind.name()).args(args);
        let child = ChildProcess::spawn_keeping(&mut command, keep).with_context(|| format!("cannot start the {name} process"))?;
        let events = EventLoop::new(&[]).with_context(|| format!("cannot watch the {name} process"))?;
        let mut process = RoleProcess {
            name: name.to_string(),
            child,
            events,
            granted: None,
            report: None,
            garbage_before_ready: None,
            exited: false,
            closed: false,
        };
        let deadline = Instant::now() + READY_TIMEOUT;
        while process.granted.is_none() {
            if let Some(line) = &process.garbage_before_ready {
                bail!("the {name} process said {line:?} before it was ready");
            }
            if process.exited || process.closed || Instant::now() >= deadline {
                bail!(
                    "the {name} process did not confirm it was ready within {} s ({})",
                    READY_TIMEOUT.as_secs(),
                    process.child.exit().map_or("still running".to_string(), |status| status.to_string())
                );
            }
            process.pump(deadline)?;
        }
        Ok(process)
    }

    /// Wait for what the child does next, at most until `until`, and take it in.
    fn pump(&mut self, until: Instant) -> anyhow::Result<()> {
        let events = self
            .events
            .wait(std::slice::from_mut(&mut self.child), Some(until))
            .with_context(|| format!("cannot watch the {} process", self.name))?;
        for event in events {
            match event {
                Event::Line(_, ChildLine::Role(RoleLine::Ready(granted))) => self.granted = Some(*granted),
                Event::Line(_, ChildLine::Role(RoleLine::Report(json))) => self.report = Some(json),
                Event::Line(_, ChildLine::Role(RoleLine::Status(_) | RoleLine::Failed(_))) => {}
                Event::Line(_, ChildLine::Garbage(line)) => {
                    if self.granted.is_none() && self.garbage_before_ready.is_none() {
                        self.garbage_before_ready = Some(line);
                    }
                }
                Event::Closed(_) => self.closed = true,
                Event::Exited(..) => self.exited = true,
                Event::Signal(_) | Event::Readable(_) | Event::Stopped(_) | Event::Continued(_) => {}
            }
        }
        Ok(())
    }

    /// What it was granted and its typed report, once it exits successfully within `timeout`.
    pub(super) fn finish<R: DeserializeOwned>(mut self, timeout: Duration) -> anyhow::Result<(Granted, R)> {
        let deadline = Instant::now() + timeout;
        // Both: its last lines may come after its exit is seen, and its exit after its stdout
        // closes.
        while !(self.exited && self.closed) {
            if Instant::now() >= deadline {
                bail!("the {} process did not finish in time", self.name);
            }
            self.pump(deadline)?;
        }
        let status = self.child.exit().ok_or_else(|| anyhow!("the {} process ended unseen", self.name))?;
        if !status.success() {
            bail!("the {} process failed ({status})", self.name);
        }
        let json = self.report.take().ok_or_else(|| anyhow!("the {} process printed no report", self.name))?;
        let report = serde_json::from_str(&json).with_context(|| format!("the {} process's report {json:?} cannot be read", self.name))?;
        let granted = self.granted.take().expect("a started process has confirmed it is ready");
        Ok((granted, report))
    }
}

// A `RoleProcess` that is dropped early kills and reaps its child (`ChildProcess`'s own drop):
// a zombie still holds its iceoryx2 port slots.

/// The histogram tagged `tag` of a log read from `path`, taken out of it.
pub(super) fn take(histograms: &mut Vec<(String, Histogram<u64>)>, tag: &str, path: &Path) -> anyhow::Result<Histogram<u64>> {
    let i = histograms.iter().position(|(t, _)| t == tag).ok_or_else(|| anyhow!("{} holds no histogram {tag}", path.display()))?;
    Ok(histograms.remove(i).1)
}

// ---------------------------------------------------------------------------------------------
// The three measurements
// ---------------------------------------------------------------------------------------------

pub(super) fn role_args(placement: &RolePlacement, rate: u32, ticks: u64, wait: WaitStrategy, run_id: &str, out: &Path) -> Vec<String> {
    vec![
        "--placement".into(),
        placement.to_arg(),
        "--rate".into(),
        rate.to_string(),
        "--ticks".into(),
        ticks.to_string(),
        "--run-id".into(),
        run_id.to_string(),
        "--wait".into(),
        wait.name().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]
}

/// How long a measurement of `ticks` may take before the bench gives up on it.
pub(super) fn patience(rate: u32, ticks: u64) -> Duration {
    Duration::from_secs_f64(ticks as f64 / f64::from(rate) * 1.5 + 60.0)
}

pub(super) struct TimerFloor {
    pub(super) lateness: Histogram<u64>,
    pub(super) granted: Granted,
}

impl TimerFloor {
    /// The next slice's wake-ups too.
    pub(super) fn add(&mut self, slice: &TimerFloor) -> anyhow::Result<()> {
        self.lateness.add(&slice.lateness).map_err(|e| anyhow!("cannot merge the timer floor's slices: {e:?}"))
    }
}

pub(super) fn timer_floor(plan: &Plan, ticks: u64, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<TimerFloor> {
    let path = dir.join("timer-floor.hlog");
    let args = role_args(graph.get(Role::Plant), plan.rate, ticks, WaitStrategy::Event, "", &path);
    let process = RoleProcess::start("timer floor", FloorProcess::Timer, &args)?;
    let (granted, _): (Granted, TimerReport) = process.finish(patience(plan.rate, ticks))?;
    let mut logs = read_log(&path)?;
    Ok(TimerFloor { lateness: take(&mut logs, "timer_floor", &path)?, granted })
}

/// One run of the transport floor: the bare three-hop ping-pong of `kestrel bench-role`.
pub(crate) struct FloorSpec {
    /// Ticks per second of its plant-like end (ignored in lockstep but for the bench's patience).
    pub rate: u32,
    pub ticks: u64,
    pub wait: WaitStrategy,
    /// No clock: each tick as soon as the last reply came.
    pub lockstep: bool,
    /// One letter of its run id, for the strategy measured.
    pub tag: char,
}

pub(crate) struct TransportFloor {
    pub end_to_end: Histogram<u64>,
    /// Plant to observer, observer to controller, controller to plant.
    pub hops: [Histogram<u64>; 3],
    pub(super) wake: Histogram<u64>,
    pub(super) ticks: u64,
    pub(super) misses: u64,
    pub(super) stale_replies: u64,
    /// From the first tick's publish to the last reply, s.
    pub flown_s: f64,
    pub(super) granted: TransportGranted,
    pub leftovers: Vec<String>,
}

impl TransportFloor {
    /// The next slice's figures too.
    pub(super) fn add(&mut self, slice: &TransportFloor) -> anyhow::Result<()> {
        let merge = |into: &mut Histogram<u64>, from: &Histogram<u64>| {
            into.add(from).map_err(|e| anyhow!("cannot merge the transport floor's slices: {e:?}"))
        };
        merge(&mut self.end_to_end, &slice.end_to_end)?;
        for (into, from) in self.hops.iter_mut().zip(&slice.hops) {
            merge(into, from)?;
        }
        merge(&mut self.wake, &slice.wake)?;
        self.ticks += slice.ticks;
        self.misses += slice.misses;
        self.stale_replies += slice.stale_replies;
        self.flown_s += slice.flown_s;
        self.leftovers.extend(slice.leftovers.iter().cloned());
        Ok(())
    }
}

pub(crate) fn transport_floor(spec: &FloorSpec, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<TransportFloor> {
    // Short: the run id is part of every socket path of the run, which must fit in 108 bytes;
    // unguessable, so that nobody makes its files first; locked, so that `kestrel clean`
    // reclaims it if the bench is killed.
    let run_id = format!("b{}-{}", runtime::runs::random_hex(4), spec.tag);
    let lock = runtime::channel::Namespace::take_run(&run_id).with_context(|| format!("cannot take run id {run_id}"))?;
    Namespace::cleanup(&run_id);
    let result = (|| {
        let (wait, ticks) = (spec.wait, spec.ticks);
        let args = |role: Role, path: &Path| {
            let mut args = role_args(graph.get(role), spec.rate, ticks, wait, &run_id, path);
            if spec.lockstep && role == Role::Plant {
                args.push("--lockstep".into());
            }
            args
        };
        let paths = ["transport-observer.hlog", "transport-controller.hlog", "transport-plant.hlog"].map(|f| dir.join(f));
        let observer = RoleProcess::start("transport observer", FloorProcess::TransportObserver, &args(Role::Observer, &paths[0]))?;
        let controller = RoleProcess::start("transport controller", FloorProcess::TransportController, &args(Role::Controller, &paths[1]))?;
        let plant = RoleProcess::start("transport plant", FloorProcess::TransportPlant, &args(Role::Plant, &paths[2]))?;
        let (plant_granted, plant_report): (Granted, TransportPlantReport) = plant.finish(patience(spec.rate, ticks))?;
        let (observer_granted, _): (Granted, HopReport) = observer.finish(Duration::from_secs(20))?;
        let (controller_granted, _): (Granted, HopReport) = controller.finish(Duration::from_secs(20))?;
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
            ticks: plant_report.ticks,
            misses: plant_report.misses,
            stale_replies: plant_report.stale_replies,
            flown_s: plant_report.flown_s,
            granted: TransportGranted { plant: plant_granted, observer: observer_granted, controller: controller_granted },
            leftovers: Vec::new(),
        })
    })();
    Namespace::cleanup(&run_id);
    let leftovers = Namespace::leftovers(&run_id);
    drop(lock);
    let mut floor = result?;
    floor.leftovers = leftovers;
    Ok(floor)
}

// ---------------------------------------------------------------------------------------------
// The machine floor (`bench::machine`): the bench's side
// ---------------------------------------------------------------------------------------------

/// One run of the machine floor, as the bench reads it back: per mechanism (in
/// [`Wake::ALL`]'s order), end to end and each hop.
pub(crate) struct MachineFloor {
    pub end_to_end: [Histogram<u64>; 3],
    /// `[hop][mechanism]`: plant to observer, observer to controller, controller to plant.
    pub hops: [[Histogram<u64>; 3]; 3],
    pub(super) ticks: u64,
    pub(super) misses: [u64; 3],
    pub(super) stale_replies: u64,
    pub(super) granted: TransportGranted,
}

impl MachineFloor {
    /// The next slice's figures too.
    pub(super) fn add(&mut self, slice: &MachineFloor) -> anyhow::Result<()> {
        let merge = |into: &mut Histogram<u64>, from: &Histogram<u64>| {
            into.add(from).map_err(|e| anyhow!("cannot merge the machine floor's slices: {e:?}"))
        };
        for (into, from) in self.end_to_end.iter_mut().zip(&slice.end_to_end) {
            merge(into, from)?;
        }
        for (into, from) in self.hops.iter_mut().flatten().zip(slice.hops.iter().flatten()) {
            merge(into, from)?;
        }
        self.ticks += slice.ticks;
        for (into, from) in self.misses.iter_mut().zip(slice.misses) {
            *into += from;
        }
        self.stale_replies += slice.stale_replies;
        Ok(())
    }

    /// A copy (histograms are not `Copy`; the bench merges slices into the first one's copy).
    pub(super) fn duplicate(&self) -> MachineFloor {
        MachineFloor {
            end_to_end: self.end_to_end.clone(),
            hops: self.hops.clone(),
            ticks: self.ticks,
            misses: self.misses,
            stale_replies: self.stale_replies,
            granted: self.granted.clone(),
        }
    }
}

/// A descriptor made here, owned until the floor's processes have inherited it.
fn owned(fd: libc::c_int, what: &str) -> anyhow::Result<OwnedFd> {
    if fd < 0 {
        bail!("cannot make the machine floor's {what}: {}", std::io::Error::last_os_error());
    }
    // SAFETY: a fresh descriptor nobody else owns.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

/// Run the machine floor for `ticks` ticks at `rate` with the graph's placement; its logs go
/// in `dir`.
pub(super) fn machine_floor(rate: u32, ticks: u64, graph: &GraphPlacement, dir: &Path) -> anyhow::Result<MachineFloor> {
    // SAFETY: memfd_create with a constant name; eventfd and socketpair into locals.
    let page = owned(unsafe { libc::memfd_create(c"kestrel-machine-floor".as_ptr(), libc::MFD_CLOEXEC) }, "page")?;
    // SAFETY: sizing the memfd just made.
    if unsafe { libc::ftruncate(page.as_raw_fd(), PAGE as libc::off_t) } != 0 {
        bail!("cannot size the machine floor's page: {}", std::io::Error::last_os_error());
    }
    let mut fds = vec![page];
    for _ in 0..3 {
        // SAFETY: a blocking eventfd, closed at exec unless kept.
        fds.push(owned(unsafe { libc::eventfd(0, libc::EFD_CLOEXEC) }, "eventfd")?);
    }
    let (mut writers, mut readers) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        let mut pair = [-1; 2];
        // SAFETY: socketpair writes two descriptors into the array, or none (then -1 stays).
        unsafe { libc::socketpair(libc::AF_UNIX, libc::SOCK_DGRAM | libc::SOCK_CLOEXEC, 0, pair.as_mut_ptr()) };
        writers.push(owned(pair[0], "socket pair")?);
        readers.push(owned(pair[1], "socket")?);
    }
    fds.extend(writers);
    fds.extend(readers);
    let raw: Vec<RawFd> = fds.iter().map(AsRawFd::as_raw_fd).collect();
    let list = raw.iter().map(ToString::to_string).collect::<Vec<_>>().join(",");
    let paths = ["machine-observer.hlog", "machine-controller.hlog", "machine-plant.hlog"].map(|f| dir.join(f));
    let args = |role: Role, path: &Path| {
        let mut args = role_args(graph.get(role), rate, ticks, runtime::channel::WaitStrategy::Event, "", path);
        args.extend(["--fds".to_string(), list.clone()]);
        args
    };
    let observer = RoleProcess::start_keeping("machine observer", FloorProcess::MachineObserver, &args(Role::Observer, &paths[0]), &raw)?;
    let controller =
        RoleProcess::start_keeping("machine controller", FloorProcess::MachineController, &args(Role::Controller, &paths[1]), &raw)?;
    let plant = RoleProcess::start_keeping("machine plant", FloorProcess::MachinePlant, &args(Role::Plant, &paths[2]), &raw)?;
    // Every process holds its own copies now.
    drop(fds);
    let (plant_granted, report): (Granted, MachinePlantReport) = plant.finish(patience(rate, ticks))?;
    let (observer_granted, _): (Granted, HopReport) = observer.finish(Duration::from_secs(20))?;
    let (controller_granted, _): (Granted, HopReport) = controller.finish(Duration::from_secs(20))?;
    let mut logs = Vec::new();
    for path in &paths {
        logs.push(read_log(path).context("the machine floor's logs")?);
    }
    let mut take_all = |i: usize, what: &str| -> anyhow::Result<[Histogram<u64>; 3]> {
        let (path, log) = (&paths[i], &mut logs[i]);
        let [a, b, c] = Wake::ALL.map(|w| format!("machine_{}_{what}", w.name()));
        Ok([take(log, &a, path)?, take(log, &b, path)?, take(log, &c, path)?])
    };
    let end_to_end = take_all(2, "end_to_end")?;
    let hops = [take_all(0, HOP_NAMES[0])?, take_all(1, HOP_NAMES[1])?, take_all(2, HOP_NAMES[2])?];
    Ok(MachineFloor {
        end_to_end,
        hops,
        ticks: report.ticks,
        misses: report.misses,
        stale_replies: report.stale_replies,
        granted: TransportGranted { plant: plant_granted, observer: observer_granted, controller: controller_granted },
    })
}
