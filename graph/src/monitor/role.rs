//! The monitor as a process: its ports and flags, the poll loop that drains every channel off
//! the real-time core, and the end of its records.

use super::*;

/// How often the monitor prints its status line.
pub(super) const STATUS_EVERY: Duration = Duration::from_millis(250);

/// The monitor's subscriptions: every channel of the run, polled.
pub(super) struct Ports {
    pub(super) sensors: Receiver<Sensors>,
    pub(super) truth: Receiver<Truth>,
    pub(super) estimates: Receiver<Estimate>,
    pub(super) commands: Receiver<CommandMessage>,
    pub(super) acks: Receiver<ControlAck>,
    /// The supervisor's notice that the plant has ended.
    pub(super) control: Receiver<ControlRequest>,
    pub(super) _node: Node,
}

impl Ports {
    pub(super) fn open(args: &RoleArgs) -> Result<Self, IpcError> {
        let node = Namespace::new(&args.run_id)?.node("monitor")?;
        Ok(Self {
            sensors: node.polling_receiver(&SENSORS)?,
            truth: node.polling_receiver(&TRUTH)?,
            estimates: node.polling_receiver(&ESTIMATE)?,
            commands: node.polling_receiver(&COMMAND)?,
            acks: node.polling_receiver(&CONTROL_ACK)?,
            control: node.polling_receiver(&CONTROL)?,
            _node: node,
        })
    }
}

/// The monitor's own flags: `--segment N` (1 for the first monitor of a flight; a restarted
/// one writes segment N's files) and `--active-generation G` (the controller generation the
/// plant applies as it starts).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MonitorArgs {
    /// Its segment.
    pub segment: u32,
    /// The generation active when it starts.
    pub active_generation: u64,
    /// The flight's planned faults (`--planned-fault ROLE=FAULT`), which it logs at their ticks.
    pub planned_faults: Vec<(String, Fault)>,
    /// Serve the live view there (`--live ADDR`, [`crate::live`]).
    pub live: Option<std::net::SocketAddr>,
    /// Its clients may set parameters and swap (`--live-control on`, [`crate::live_control`]).
    pub live_control: bool,
    /// Where the host-noise probe runs (`--noise-probe core=N,priority=fifo:M,lock=off`): the
    /// plant's core, above the pipeline's priority ([`runtime::host_noise`]).
    pub noise_probe: Option<RolePlacement>,
    /// The plant is this program of one's own (`--plant-program 'exec PATH ARGS'`), which no
    /// replay can re-run: the log says so, and holds every tick whole (digests would stand for
    /// samples nothing could recompute).
    pub plant_program: Option<String>,
}

impl MonitorArgs {
    /// Read the monitor's own flags.
    pub fn parse(args: &[String]) -> Result<Self, String> {
        let mut parsed = MonitorArgs {
            segment: 1,
            active_generation: FIRST_GENERATION,
            planned_faults: Vec::new(),
            live: None,
            live_control: false,
            noise_probe: None,
            plant_program: None,
        };
        let mut args = args.iter();
        while let Some(flag) = args.next() {
            let value = args.next().ok_or_else(|| format!("the monitor's {flag} needs a value"))?;
            let number = || {
                value
                    .parse::<u64>()
                    .ok()
                    .filter(|n| *n >= 1)
                    .ok_or_else(|| format!("the monitor's {flag} {value:?}: expected a number from 1"))
            };
            match flag.as_str() {
                "--segment" => {
                    parsed.segment = u32::try_from(number()?).map_err(|_| format!("the monitor's --segment {value:?} is too large"))?
                }
                "--active-generation" => parsed.active_generation = number()?,
                "--planned-fault" => {
                    let planned = value.split_once('=').and_then(|(role, fault)| Some((role.to_string(), Fault::parse(fault).ok()?)));
                    parsed
                        .planned_faults
                        .push(planned.ok_or_else(|| format!("the monitor's --planned-fault {value:?}: expected ROLE=FAULT"))?);
                }
                "--live" => {
                    parsed.live = Some(
                        value.parse().map_err(|_| format!("the monitor's --live {value:?}: expected an address such as 127.0.0.1:8765"))?,
                    )
                }
                "--live-control" => {
                    parsed.live_control = match value.as_str() {
                        "on" => true,
                        "off" => false,
                        _ => return Err(format!("the monitor's --live-control {value:?}: expected on or off")),
                    }
                }
                "--noise-probe" => {
                    parsed.noise_probe =
                        Some(RolePlacement::from_arg(value).map_err(|e| format!("the monitor's --noise-probe {value:?}: {e}"))?)
                }
                "--plant-program" => parsed.plant_program = Some(value.clone()),
                other => return Err(format!("unexpected argument {other:?} for the monitor")),
            }
        }
        Ok(parsed)
    }
}

/// The names of segment `segment`'s files: the trajectory, the flight log and the histogram
/// log (`trajectory.csv`, `flight.mcap`, `histograms.hlog` for the first; `-N` before the
/// extension for the others).
pub fn segment_files(segment: u32) -> [String; 3] {
    let suffix = if segment <= 1 { String::new() } else { format!("-{segment}") };
    [format!("trajectory{suffix}.csv"), format!("flight{suffix}.mcap"), format!("histograms{suffix}.hlog")]
}

/// The monitor role of the run `args` names, until the plant's STOP (or the supervisor's notice
/// that the plant has ended): the trajectory CSV, the flight log and the histogram log of its
/// segment go into the run directory; a status line is printed about every quarter second. A
/// record that cannot be written (a full disk) is closed and the monitor goes on: the flight
/// never depends on it.
pub fn run_monitor(args: &RoleArgs, own: &MonitorArgs) -> Result<MonitorReport, MonitorError> {
    let ports = Ports::open(args)?;
    let flown = crate::Config::from_file(&args.config)?;
    let mut monitor = Monitor::create(&args.run_dir, own, &flown.record)?;
    let period_ns = (flown.plant.dt * 1e9).round() as u64;
    // The wall clock only names when the flight began; nothing a tick computes reads it.
    let started = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    if let Some(log) = &mut monitor.flight_log {
        // What reproduces the flight, before its first message (`kestrel replay`).
        let seed = flown.seed;
        log.set_vehicle(flown.vehicle.arm_length);
        log.set_tunables(&flown.controller);
        let config = std::fs::read_to_string(&args.config).map_err(|e| MonitorError::io(&args.config, e))?;
        log.attachment("config.toml", "application/toml", config.as_bytes());
        let info = FlightInfo::new(&args.run_id, args.mode.name(), seed, config).with_plant(own.plant_program.clone()).started_at(started);
        log.metadata(FLIGHT_METADATA, info.to_entries());
    }
    monitor.faults = FaultSchedule::new(&args.faults);
    let start = std::time::Instant::now();
    let mut last_status = start;
    say_ready(&runtime::placement::apply(&args.placement));
    // After the placement, which the probe thread does not inherit: it takes its own.
    monitor.timing.start_probe(args.mode, own.noise_probe.as_ref(), period_ns);
    // After the placement: the live view's threads inherit the monitor's core, never the loop's.
    if let (Some(address), Some(log)) = (own.live, &mut monitor.flight_log) {
        // The flight never depends on its live view: one that cannot start is told of, not fatal.
        let control = own.live_control.then(|| LiveControl::new(&args.run_id, flown.controller.clone()));
        if let Err(error) =
            Live::start(address, &format!("kestrel {}", args.run_id), started, control).and_then(|live| log.attach_live(live))
        {
            // Nor on its stderr: a reader that has gone loses the line (no panic).
            use std::io::Write as _;
            let _ = writeln!(std::io::stderr(), "kestrel monitor: {error}; the flight goes on without it");
        }
    }
    loop {
        monitor.drain(&ports)?;
        monitor.finish_ready();
        if last_status.elapsed() >= STATUS_EVERY {
            say_status(&monitor.status());
            last_status = std::time::Instant::now();
        }
        if monitor.stop.is_some_and(|(stop, _)| monitor.next_to_finish >= stop.tick || monitor.waiting_for_first_tick) {
            break;
        }
        std::thread::sleep(POLL);
    }
    monitor.close(start.elapsed())
}

impl Monitor {
    /// A monitor writing segment `own.segment`'s records into `run_dir`.
    pub(super) fn create(run_dir: &Path, own: &MonitorArgs, record: &RecordConfig) -> Result<Self, MonitorError> {
        let [csv_name, log_name, hlog_name] = segment_files(own.segment);
        let csv_path = run_dir.join(csv_name);
        let csv = match record.trajectory {
            true => Some(trajectory::create(&csv_path).map_err(|e| MonitorError::io(&csv_path, e.into()))?),
            false => None,
        };
        let mut flight_log = FlightLog::create(&run_dir.join(log_name), Source::Monitor)?;
        // A plant of one's own cannot be re-simulated to restore what digests stand for.
        flight_log.set_sample_every(if own.plant_program.is_some() { 1 } else { record.sample_every });
        Ok(Monitor {
            ring: vec![Slot { tick: u64::MAX, ..Slot::default() }; RING],
            next_to_finish: 0,
            timing: TickTiming::new(),
            tracking: TrackingMetrics::default(),
            truth_digest: Digest::new(),
            command_digest: Digest::new(),
            dropped: Dropped::default(),
            position_error: 0.0,
            trajectory: csv,
            trajectory_path: csv_path,
            histogram_path: run_dir.join(hlog_name),
            flight_log: Some(flight_log),
            last_applied_command: None,
            activations: [(0, own.active_generation); 8],
            activation_count: 1,
            latest_sensors_tick: 0,
            stop: None,
            stop_seen: false,
            waiting_for_first_tick: own.segment > 1,
            first_tick: 0,
            segment: own.segment,
            record_error: None,
            faults: FaultSchedule::default(),
            planned_faults: {
                let mut planned = own.planned_faults.clone();
                planned.sort_by_key(|(_, f)| f.tick);
                planned
            },
            next_planned: 0,
            run_dir: run_dir.to_path_buf(),
            described: Vec::with_capacity(16),
        })
    }

    /// The supervisor's notice that the plant has ended after `ticks` ticks: the STOP, if the
    /// channels never brought it (dropped, or sent before this monitor started).
    pub(super) fn flight_ended(&mut self, ticks: u64) {
        if self.stop.is_none() {
            self.stop = Some((Header { tick: ticks, ..Header::default() }, [f64::NAN; 4]));
        }
    }

    /// Take everything the channels hold, logging each message as it comes.
    pub(super) fn drain(&mut self, ports: &Ports) -> Result<(), IpcError> {
        self.drain_data(ports)?;
        let mut ended = None;
        while let Some((_, request)) = ports.control.try_receive()? {
            if request.kind() == Ok(RequestKind::FlightEnded) {
                ended = Some(request.tick);
            }
        }
        if let Some(ticks) = ended {
            // The supervisor sends FlightEnded after the plant has exited, so whatever the
            // plant published (its last sensors, its STOP) is in the buffers by now, possibly
            // after the drain above: take it before ending without it.
            self.drain_data(ports)?;
            self.flight_ended(ticks);
        }
        Ok(())
    }

    /// Take everything the data channels hold.
    pub(super) fn drain_data(&mut self, ports: &Ports) -> Result<(), IpcError> {
        // Sensors first: everything of tick k was published before sensors[k+1], so once
        // sensors[k+1] is seen here, the drains below find the rest of tick k.
        while let Some((header, message)) = ports.sensors.try_receive()? {
            if header.is_warmup() {
                continue;
            }
            if header.is_stop() {
                self.stop = Some((header, message.applied_thrusts));
                self.stop_seen = true;
            } else {
                if self.waiting_for_first_tick {
                    // A restarted monitor: its records begin here.
                    self.waiting_for_first_tick = false;
                    (self.next_to_finish, self.first_tick) = (header.tick, header.tick);
                    self.log_held(0..header.tick);
                }
                self.latest_sensors_tick = self.latest_sensors_tick.max(header.tick);
                if self.logs_on_arrival(header.tick) {
                    self.log_messages(&Slot { sensors: Some((header, message)), ..Slot::default() }, true);
                } else {
                    self.slot(header.tick).sensors = Some((header, message));
                }
            }
        }
        // Acknowledged switches: the plant sends each before sensors[K+1], so after the sensors.
        while let Some((header, ack)) = ports.acks.try_receive()? {
            self.ack_arrived(&header, &ack);
        }
        while let Some((header, message)) = ports.truth.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                self.truth_arrived(&header, &message);
                if self.logs_on_arrival(header.tick) {
                    self.log_messages(&Slot { truth: Some((header, message)), ..Slot::default() }, true);
                } else {
                    self.slot(header.tick).truth = Some((header, message));
                }
            }
        }
        while let Some((header, message)) = ports.estimates.try_receive()? {
            if !header.is_stop() && !header.is_warmup() {
                if self.logs_on_arrival(header.tick) {
                    self.log_messages(&Slot { estimate: Some((header, message)), ..Slot::default() }, true);
                } else {
                    self.slot(header.tick).estimate = Some((header, message));
                }
            }
        }
        while let Some((header, message)) = ports.commands.try_receive()? {
            if !header.is_warmup() {
                // A command the tick has no room for is logged at once: out of order, not lost.
                if self.logs_on_arrival(header.tick) || !self.slot(header.tick).store_command(header, message) {
                    let mut single = Slot::default();
                    single.store_command(header, message);
                    self.log_messages(&single, true);
                }
            }
        }
        Ok(())
    }

    /// Close the records and give the report (with the first error writing them, if any).
    pub(super) fn close(mut self, length: Duration) -> Result<MonitorReport, MonitorError> {
        self.log_held(self.next_to_finish..u64::MAX);
        if let Some(mut csv) = self.trajectory.take() {
            if let Err(error) = csv.flush() {
                self.record_failed(&format!("cannot write {}", self.trajectory_path.display()), error);
            }
        }
        if let Some(log) = self.flight_log.take() {
            if let Err(error) = log.finish() {
                self.record_failed("the flight log", error);
            }
        }
        if let Err(error) = self.timing.ledger().write_log(&self.histogram_path, length) {
            self.record_failed(&format!("cannot write {}", self.histogram_path.display()), error);
        }
        let timing = self.timing.end();
        Ok(MonitorReport {
            ticks: self.next_to_finish,
            ledger: timing.ledger.summary(),
            misses: timing.misses,
            platform_misses: timing.platform_misses,
            host_misses: timing.host_misses,
            runtime_misses: timing.runtime_misses,
            unexplained: timing.unexplained,
            host_noise: timing.host_noise,
            miss_ticks: timing.miss_ticks,
            dropped: self.dropped,
            tracking_rms: TrackedErrors::from_array(self.tracking.rms()),
            tracking_max: TrackedErrors::from_array(self.tracking.max()),
            saturation: self.tracking.saturation(),
            truth_digest: self.truth_digest.hex(),
            command_digest: self.command_digest.hex(),
            segment: self.segment,
            first_tick: self.first_tick,
            stop_seen: self.stop_seen,
            record_error: self.record_error,
            slices: timing.slices,
            pid: std::process::id(),
        })
    }
}
