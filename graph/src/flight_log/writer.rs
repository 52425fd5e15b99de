//! The flight log's writer ([`FlightLog`]): every message as the monitor (or the in-process
//! loop) logs it, the ledger rows, the events, the metadata and the attachments, in chunks of
//! [`CHUNK_SECONDS`] of simulated time, each pushed to the disk as it closes.

use super::*;

/// The monitor's ledger of one finished tick.
#[derive(Debug, Clone, Copy)]
pub struct FinishedTick<'a> {
    pub tick: u64,
    /// The tick's simulated time, from any of its messages that arrived.
    pub sim_time: Option<f64>,
    pub missed: bool,
    /// Over that miss the plant applied the safe command, not the held one.
    pub safe_command: bool,
    pub platform_miss: bool,
    pub host_miss: bool,
    pub applied_generation: Option<u64>,
    pub tracked: bool,
    pub saturated: bool,
    pub latency_ns: &'a [u64; Stage::COUNT],
    /// What stands for the samples of the tick the log does not hold.
    pub digests: TickDigests,
}

pub(super) fn nanoseconds(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e9).round() as u64
    } else {
        0
    }
}

/// Simulated seconds a chunk of the log spans at most. Each chunk is closed and pushed to the
/// file when its last tick is logged, so a log whose writer dies (a SIGKILL, a full disk, a
/// power cut) reads up to its last closed chunk: at most this much of the flight is lost.
pub const CHUNK_SECONDS: f64 = 1.0;

/// Pushes what the writer has written from the page cache to the disk (`fdatasync`) on a
/// thread of its own, so that the writer never waits for the disk (a sync takes milliseconds,
/// tens on a busy disk); a request made while another waits is the same request.
pub(super) struct Syncer {
    request: Option<std::sync::mpsc::SyncSender<()>>,
    thread: Option<std::thread::JoinHandle<Option<String>>>,
}

impl Syncer {
    fn start(file: File) -> std::io::Result<Self> {
        let (request, requests) = std::sync::mpsc::sync_channel::<()>(1);
        let thread = std::thread::Builder::new().name("flight-log-sync".into()).spawn(move || {
            let mut error = None;
            for () in requests {
                if let Err(e) = file.sync_data() {
                    error.get_or_insert_with(|| format!("cannot push it to the disk: {e}"));
                }
            }
            error
        })?;
        Ok(Self { request: Some(request), thread: Some(thread) })
    }

    fn sync(&self) {
        if let Some(request) = &self.request {
            // Full: a sync is already waiting to start, and it covers what was written since.
            let _ = request.try_send(());
        }
    }

    /// Wait for the syncs asked for; the first error.
    fn stop(&mut self) -> Option<String> {
        self.request = None;
        let thread = self.thread.take()?;
        thread.join().unwrap_or_else(|_| Some("its sync thread panicked".into()))
    }
}

/// An MCAP flight log being written.
pub struct FlightLog {
    path: PathBuf,
    writer: Option<McapWriter>,
    source: Source,
    /// The longest a chunk spans, simulated seconds.
    chunk_seconds: f64,
    /// Ticks per chunk, from `chunk_seconds` and the tick length once it is known (0 before).
    ticks_per_chunk: u64,
    /// Each closed chunk goes to the disk, so that a power cut loses at most the open one.
    syncer: Syncer,
    /// Per channel slot ([`TOPICS`] order, then the 3D panel's from [`POSE`] on, then later
    /// generations' commands):
    /// its id and its next sequence number; None for a topic this source has no channel of.
    channels: Vec<Option<(u16, u32)>>,
    /// The schema of commands, for a later generation's channel.
    command_schema: u16,
    /// (generation, slot) of every generation after the first whose commands have a channel.
    generation_slots: Vec<(u64, usize)>,
    /// One message's encoding, reused for every message.
    buffer: Vec<u8>,
    pending: [Option<(Header, ControlAck)>; PENDING_EVENTS],
    /// A message went into the open chunk since it began.
    chunk_has_messages: bool,
    /// Metadata records waiting for the open chunk to close ([`FlightLog::metadata`]).
    pending_metadata: Vec<mcap::records::Metadata>,
    /// Simulated seconds per tick, learnt from the first message past tick 0 (to time an event
    /// whose tick has no message).
    seconds_per_tick: f64,
    /// The first write error; later writes are skipped and `finish` reports it.
    error: Option<String>,
    /// What each channel slot carries (topic, schema), for the live view.
    descriptors: Vec<Option<ChannelDescriptor>>,
    /// The live view, when the flight serves one: every message goes to it too (throttled).
    live: Option<Live>,
    /// The flight's running counts for the live view's ledger rows.
    live_counts: pb::LiveCounts,
    /// The vehicle's arm length, m, for the scene's model ([`FlightLog::set_vehicle`]); no
    /// scene is written without it.
    arm_length: Option<f64>,
    /// The landing pad's x and y: under the first position logged.
    pad: Option<[f64; 2]>,
    /// Every this many ticks the log holds a tick whole ([`FlightLog::set_sample_every`]).
    sample_every: u64,
    /// The vehicle's trail ([`TRAIL_TOPIC`]): body poses from the truth samples.
    trail: Trail<Pose>,
    /// The reference path ([`REFERENCE_PATH_TOPIC`]): the applied commands' positions.
    reference_path: Trail<Point3>,
    /// What each parameter index of a `ParameterSet` names: the flight's
    /// ([`FlightLog::set_tunables`]), the built-in ones until it is told.
    tunables: Vec<controller::Tunable>,
}

/// A channel of the log, as the live view advertises it.
#[derive(Debug, Clone)]
pub(super) struct ChannelDescriptor {
    topic: String,
    schema: Schema,
}

impl FlightLog {
    /// Create the log at `path` with the channels of `source`; a chunk spans [`CHUNK_SECONDS`].
    pub fn create(path: &Path, source: Source) -> Result<Self, FlightLogError> {
        Self::with_chunk_seconds(path, source, CHUNK_SECONDS)
    }

    /// [`FlightLog::create`] with chunks of at most `chunk_seconds` of simulated time (at least
    /// one tick each).
    pub fn with_chunk_seconds(path: &Path, source: Source, chunk_seconds: f64) -> Result<Self, FlightLogError> {
        let fail = |message: String| FlightLogError::Write { path: path.display().to_string(), message };
        let file = File::create(path).map_err(|e| fail(e.to_string()))?;
        let syncer = Syncer::start(file.try_clone().map_err(|e| fail(e.to_string()))?).map_err(|e| fail(e.to_string()))?;
        let spill_dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
        // zstd level 1, compressed on the monitor's own thread (no helper threads beside the
        // real-time core): measured on a 30 s lockstep flight, both faster and smaller than
        // level 3 (15.8 MB against 18.1 MB; the full-precision digits barely compress).
        let mut writer = McapWriter::create(file, spill_dir, "", concat!("kestrel ", env!("CARGO_PKG_VERSION")), 1)
            .map_err(|e| fail(format!("cannot start it: {e}")))?;
        let count = match source {
            Source::Monitor => TOPICS.len(),
            Source::InProcess => 4,
        };
        let mut channels = vec![None; FIXED_CHANNELS];
        let mut descriptors = vec![None; FIXED_CHANNELS];
        let mut command_schema = 0;
        let fixed = schemas().into_iter().take(count).enumerate().map(|(i, schema)| (i, TOPICS[i], schema));
        let foxglove = [
            (POSE, POSE_TOPIC, foxglove_schema::<FrameTransform>()),
            (REFERENCE, REFERENCE_TOPIC, foxglove_schema::<FrameTransform>()),
            (SCENE, SCENE_TOPIC, foxglove_schema::<SceneUpdate>()),
            (TRAIL, TRAIL_TOPIC, foxglove_schema::<PosesInFrame>()),
            (REFERENCE_PATH, REFERENCE_PATH_TOPIC, foxglove_schema::<SceneUpdate>()),
        ];
        // The events' Log messages only where there are events: a monitor's log.
        let log = (count == TOPICS.len()).then(|| (LOG, LOG_TOPIC, foxglove_schema::<Log>()));
        // One schema record per schema name: the pose and the reference share theirs, the scene
        // and the reference path theirs.
        let mut schema_ids: BTreeMap<String, u16> = BTreeMap::new();
        for (slot, topic, schema) in fixed.chain(foxglove).chain(log) {
            let schema_id = match schema_ids.get(&schema.name) {
                Some(&id) => id,
                None => {
                    let id = writer.add_schema(&schema.name, &schema.encoding, &schema.data).map_err(|e| fail(e.to_string()))?;
                    *schema_ids.entry(schema.name.clone()).or_insert(id)
                }
            };
            let channel = writer.add_channel(schema_id, topic, pb::ENCODING, &BTreeMap::new()).map_err(|e| fail(e.to_string()))?;
            channels[slot] = Some((channel, 0));
            descriptors[slot] = Some(ChannelDescriptor { topic: topic.to_string(), schema });
            if slot == COMMAND {
                command_schema = schema_id;
            }
        }
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            source,
            chunk_seconds,
            ticks_per_chunk: 0,
            syncer,
            channels,
            command_schema,
            generation_slots: Vec::with_capacity(16),
            buffer: Vec::with_capacity(4096),
            pending: [None; PENDING_EVENTS],
            chunk_has_messages: false,
            pending_metadata: Vec::new(),
            seconds_per_tick: f64::NAN,
            error: None,
            descriptors,
            live: None,
            live_counts: pb::LiveCounts::default(),
            arm_length: None,
            pad: None,
            sample_every: 1,
            trail: Trail::new(),
            reference_path: Trail::new(),
            tunables: controller::TUNABLE.to_vec(),
        })
    }

    /// Hold whole only every `ticks`-th tick (`[record] sample_every`): the samples a replay
    /// recomputes go to the log at those ticks alone, and digests in the ledger stand for them
    /// at the others (the writer's caller decides which it logs, [`FlightLog::holds_whole`]).
    pub fn set_sample_every(&mut self, ticks: u64) {
        self.sample_every = ticks.max(1);
    }

    /// Whether the log holds tick `tick` whole.
    pub fn holds_whole(&self, tick: u64) -> bool {
        tick.is_multiple_of(self.sample_every)
    }

    /// The vehicle the scene draws: arms of `arm_length` m from the centre to each rotor.
    pub fn set_vehicle(&mut self, arm_length: f64) {
        self.arm_length = Some(arm_length);
    }

    /// The reference the applied command tracks at simulated time `sim_time` (its position and
    /// yaw references), as a transform from `world` to `reference`, and as the reference path's
    /// next point.
    pub fn reference(&mut self, sim_time: f64, publish_ns: u64, position_reference: &[f64; 3], yaw_reference: f64) {
        let [x, y, z] = *position_reference;
        let pose = pose_transform(sim_time, "reference", &[x, y, z, 0.0, 0.0, yaw_reference]);
        self.write(REFERENCE, sim_time, publish_ns, &pose);
        // A non-finite reference (an outside program's command may carry one: only its thrusts
        // and filter states are checked) is no point of a line.
        if position_reference.iter().all(|v| v.is_finite()) && self.reference_path.add(nanoseconds(sim_time), Point3 { x, y, z }) {
            let path = reference_path_message(sim_time, self.reference_path.points());
            self.write(REFERENCE_PATH, sim_time, publish_ns, &path);
        }
    }

    /// Serve the log's messages live as well (throttled, [`Live::log`]): every channel it has
    /// now and every one it makes later is advertised.
    pub fn attach_live(&mut self, mut live: Live) -> Result<(), LiveError> {
        for (slot, descriptor) in self.descriptors.iter().enumerate() {
            if let Some(d) = descriptor {
                live.add_channel(slot, &d.topic, &d.schema, slot != EVENTS && slot != LOG, latched_messages(slot))?;
            }
        }
        self.live = Some(live);
        Ok(())
    }

    fn write<M: Message>(&mut self, channel: usize, sim_time: f64, publish_ns: u64, message: &M) {
        // A log that can no longer be written still feeds the live view.
        if self.error.is_some() && self.live.is_none() {
            return;
        }
        let Some(Some((channel_id, sequence))) = self.channels.get_mut(channel) else { return };
        self.buffer.clear();
        message.encode(&mut self.buffer).expect("a Vec grows to hold any message");
        let log_time = nanoseconds(sim_time);
        if let Some(live) = self.live.as_mut().filter(|_| channel != LEDGER_TOPIC) {
            live.log(channel, log_time, &self.buffer, false);
        }
        let Some(writer) = self.writer.as_mut().filter(|_| self.error.is_none()) else { return };
        let written = writer.write_message(*channel_id, *sequence, log_time, publish_ns, &self.buffer);
        *sequence = sequence.wrapping_add(1);
        if let Err(e) = written {
            self.error = Some(e.to_string());
        }
        self.chunk_has_messages = true;
    }

    fn learn_tick_length(&mut self, header: &Header) {
        if self.seconds_per_tick.is_nan() && header.tick > 0 && header.sim_time.is_finite() && header.sim_time > 0.0 {
            self.seconds_per_tick = header.sim_time / header.tick as f64;
            self.ticks_per_chunk = ((self.chunk_seconds / self.seconds_per_tick + 1e-9).floor() as u64).max(1);
        }
    }

    /// Everything of `tick` is logged: close the chunk when the tick is its last, push it to
    /// the file (the writer writes the chunk and its message indexes and flushes its buffer)
    /// and have it synced to the disk.
    fn tick_logged(&mut self, tick: u64) {
        if self.ticks_per_chunk == 0 || !(tick + 1).is_multiple_of(self.ticks_per_chunk) || self.error.is_some() {
            return;
        }
        if let Some(writer) = &mut self.writer {
            match writer.close_chunk() {
                Ok(()) => {
                    self.chunk_has_messages = false;
                    // Metadata that came while the chunk was open goes between it and the
                    // next, pushed to the file with it.
                    if !self.pending_metadata.is_empty() {
                        self.write_pending_metadata();
                        if let Some(Err(e)) = self.writer.as_mut().map(|w| w.close_chunk()) {
                            self.error.get_or_insert(e.to_string());
                        }
                    }
                    self.syncer.sync()
                }
                Err(e) => self.error = Some(e.to_string()),
            }
        }
    }

    fn write_pending_metadata(&mut self) {
        let Some(writer) = &mut self.writer else { return };
        for metadata in self.pending_metadata.drain(..) {
            if self.error.is_some() {
                break;
            }
            if let Err(e) = writer.write_metadata(&metadata.name, &metadata.metadata) {
                self.error = Some(e.to_string());
            }
        }
    }

    pub fn sensors(&mut self, header: &Header, sensors: &Sensors) {
        self.learn_tick_length(header);
        let message = pb::Sensors::of(header, sensors);
        self.write(SENSORS, header.sim_time, header.publish_ns, &message);
    }

    pub fn truth(&mut self, header: &Header, truth: &Truth) {
        let message = pb::Truth::of(header, truth);
        self.write(TRUTH, header.sim_time, header.publish_ns, &message);
        let pose = body_transform(header.sim_time, &truth.state);
        self.write(POSE, header.sim_time, header.publish_ns, &pose);
        if self.trail.add(nanoseconds(header.sim_time), pose_of(&pose)) {
            let trail = trail_message(header.sim_time, self.trail.points());
            self.write(TRAIL, header.sim_time, header.publish_ns, &trail);
        }
        let pad = *self.pad.get_or_insert([truth.state[0], truth.state[1]]);
        let chunk_starts = header.tick == 0 || (self.ticks_per_chunk > 0 && header.tick.is_multiple_of(self.ticks_per_chunk));
        if let (Some(arm_length), true) = (self.arm_length, chunk_starts) {
            self.write(SCENE, header.sim_time, header.publish_ns, &scene_update(header.sim_time, arm_length, pad));
        }
    }

    /// The channel slot of `generation`'s commands, made when its first command comes.
    fn command_slot(&mut self, generation: u64) -> usize {
        if generation <= runtime::pipeline::FIRST_GENERATION {
            return COMMAND;
        }
        if let Some(&(_, slot)) = self.generation_slots.iter().find(|(g, _)| *g == generation) {
            return slot;
        }
        let slot = self.channels.len();
        let added = match &mut self.writer {
            Some(writer) if self.error.is_none() => {
                writer.add_channel(self.command_schema, &generation_command_topic(generation), pb::ENCODING, &BTreeMap::new())
            }
            _ => return COMMAND,
        };
        match added {
            Ok(id) => self.channels.push(Some((id, 0))),
            Err(e) => {
                self.error = Some(e.to_string());
                self.channels.push(None);
            }
        }
        let descriptor = self.descriptors[COMMAND].clone().map(|d| ChannelDescriptor { topic: generation_command_topic(generation), ..d });
        if let (Some(live), Some(d)) = (&mut self.live, &descriptor) {
            // A channel the live view cannot make is only missing there; the log has it.
            let _ = live.add_channel(slot, &d.topic, &d.schema, true, 0);
        }
        self.descriptors.push(descriptor);
        self.generation_slots.push((generation, slot));
        slot
    }

    pub fn estimate(&mut self, header: &Header, estimate: &Estimate) {
        let message = pb::Estimate::of(header, estimate);
        self.write(ESTIMATE, header.sim_time, header.publish_ns, &message);
    }

    pub fn command(&mut self, header: &Header, command: &CommandMessage) {
        let message = pb::Command::of(header, command);
        let slot = self.command_slot(header.generation);
        self.write(slot, header.sim_time, header.publish_ns, &message);
        // In process, the command is a tick's last message; the monitor's last is the ledger row.
        if self.source == Source::InProcess {
            self.tick_logged(header.tick);
        }
    }

    /// An acknowledgement from `control_ack`; written with its tick's ledger row, when that
    /// tick's simulated time is known.
    pub fn event(&mut self, header: &Header, control: &ControlAck) {
        match self.pending.iter_mut().find(|p| p.is_none()) {
            Some(slot) => *slot = Some((*header, *control)),
            // More waiting than a flight ever has: write it now, timed from the tick length.
            None => self.write_event(header, control, self.seconds_per_tick * control.tick as f64),
        }
    }

    /// The flight's `[controller]` section: its parameters name the `ParameterSet` events
    /// (a law table's keys are the flight's own, [`controller::ControllerConfig::tunables`]).
    pub fn set_tunables(&mut self, gains: &controller::ControllerConfig) {
        self.tunables = gains.tunables();
    }

    fn write_event(&mut self, header: &Header, control: &ControlAck, sim_time: f64) {
        self.live_counts.safe_command_episodes += u64::from(control.kind() == Ok(AckKind::SafeCommand));
        if control.kind() == Ok(AckKind::ParameterSet) {
            if let Some(live) = &mut self.live {
                live.parameter_set(&controller::Change { index: control.count as usize, value: control.value });
            }
        }
        let message = pb::Event {
            tick: control.tick,
            sim_time,
            kind: control.kind,
            name: match control.kind() {
                // Which parameter, and its value: the event reads on its own.
                Ok(AckKind::ParameterSet) => {
                    let change = controller::Change { index: control.count as usize, value: control.value };
                    format!("parameter set: {}", controller::tuning::describe(&self.tunables, &change))
                }
                _ => event_name(control.kind),
            },
            generation: control.generation,
            value: control.value,
            count: control.count,
            sent_at_tick: header.tick,
        };
        self.write(EVENTS, sim_time, header.publish_ns, &message);
        let level = match control.kind() {
            Ok(AckKind::SafeCommand) => log::Level::Error,
            Ok(kind)
                if kind.is_rollback() || kind == AckKind::Refused || kind == AckKind::ParametersRefused || kind == AckKind::FailedOver =>
            {
                log::Level::Warning
            }
            _ => log::Level::Info,
        };
        self.log_line(sim_time, header.publish_ns, level, &message);
    }

    /// `event` as a line of the Log panel's (`/log`): at tick K, what, of which generation.
    fn log_line(&mut self, sim_time: f64, publish_ns: u64, level: log::Level, event: &pb::Event) {
        // A parameter set's `generation` is the set's id, no controller's.
        let parameters = matches!(AckKind::try_from(event.kind), Ok(AckKind::ParameterSet | AckKind::ParametersRefused));
        let of = if event.generation > 0 && !parameters { format!(" (generation {})", event.generation) } else { String::new() };
        let line = Log {
            timestamp: Some(timestamp(sim_time)),
            level: level as i32,
            message: format!("tick {}: {}{of}", event.tick, event.name),
            name: "kestrel".into(),
            file: String::new(),
            line: 0,
        };
        self.write(LOG, sim_time, publish_ns, &line);
    }

    /// A planned fault, at its tick: `what` says what and whom (`fault: kill the controller`),
    /// `seconds` its duration (0 for none), `ticks` those of non-finite commands (0: to the end).
    pub fn fault(&mut self, tick: u64, what: String, seconds: f64, ticks: u64) {
        let sim_time = self.seconds_per_tick * tick as f64;
        let message =
            pb::Event { tick, sim_time, kind: FAULT_EVENT, name: what, generation: 0, value: seconds, count: ticks, sent_at_tick: tick };
        let now = runtime::clock::monotonic_ns();
        self.write(EVENTS, sim_time, now, &message);
        self.log_line(sim_time, now, log::Level::Warning, &message);
    }

    /// An event as another log holds it (a replay's counterfactual keeps the flight's swaps,
    /// failovers and faults at their ticks).
    pub fn logged_event(&mut self, event: &pb::Event) {
        self.write(EVENTS, event.sim_time, 0, event);
    }

    /// An MCAP attachment: a file, as Foxglove lists it beside the log (`config.toml`).
    pub fn attachment(&mut self, name: &str, media_type: &str, data: &[u8]) {
        if self.error.is_some() {
            return;
        }
        let Some(writer) = &mut self.writer else { return };
        if let Err(e) = writer.attach(0, 0, name, media_type, data) {
            self.error = Some(e.to_string());
        }
    }

    /// An MCAP metadata record named `name`, written between chunks: at once when the open
    /// chunk holds no message yet (the writer closes it first), else after the chunk
    /// closes at its last tick — closing it early would start the next chunk while messages of
    /// its ticks still come (a shadow's command, logged as it arrives), and the two chunks'
    /// time ranges would overlap. Write errors are kept for `finish`, as a message's are.
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) {
        if self.error.is_some() || self.writer.is_none() {
            return;
        }
        self.pending_metadata.push(mcap::records::Metadata { name: name.to_string(), metadata: entries });
        if !self.chunk_has_messages {
            self.write_pending_metadata();
        }
    }

    /// The ledger row of a tick the monitor has finished, and the acknowledgements about it or
    /// earlier ticks. (The channel messages are logged as they arrive, every generation's
    /// command included, whether or not it came before its tick was finished.)
    pub fn finished_tick(&mut self, tick: &FinishedTick) {
        let sim_time = tick.sim_time.unwrap_or(self.seconds_per_tick * tick.tick as f64);
        let row = pb::DeadlineLedger {
            tick: tick.tick,
            sim_time,
            missed: tick.missed,
            platform_miss: tick.platform_miss,
            applied_generation: tick.applied_generation,
            tracked: tick.tracked,
            saturated: tick.saturated,
            latency_ns: pb::Latencies::from_array(tick.latency_ns),
            host_miss: tick.host_miss,
            truth_digest: tick.digests.truth,
            signal_digest: tick.digests.signals,
            estimated: tick.digests.signals.is_some().then_some(tick.digests.estimated),
            answered: (tick.digests.answered != 0).then_some(tick.digests.answered),
            live_counts: None,
        };
        self.live_counts.misses += u64::from(tick.missed);
        self.live_counts.platform_misses += u64::from(tick.missed && tick.platform_miss);
        self.live_counts.host_misses += u64::from(tick.missed && tick.host_miss);
        self.live_counts.runtime_misses += u64::from(tick.missed && !tick.platform_miss && !tick.host_miss);
        self.live_counts.held_ticks += u64::from(tick.missed && !tick.safe_command);
        self.live_counts.safe_command_ticks += u64::from(tick.missed && tick.safe_command);
        if let Some(live) = &mut self.live {
            // The live row carries the counts so far, and a missed tick's is never throttled
            // away: a client counts every miss.
            let live_row = pb::DeadlineLedger { live_counts: Some(self.live_counts), ..row };
            self.buffer.clear();
            live_row.encode(&mut self.buffer).expect("a Vec grows to hold any message");
            live.log(LEDGER_TOPIC, nanoseconds(sim_time), &self.buffer, tick.missed);
        }
        self.write(LEDGER_TOPIC, sim_time, runtime::clock::monotonic_ns(), &row);
        for i in 0..PENDING_EVENTS {
            if let Some((header, control)) = self.pending[i] {
                if control.tick <= tick.tick {
                    self.pending[i] = None;
                    let at = if control.tick == tick.tick { sim_time } else { self.seconds_per_tick * control.tick as f64 };
                    self.write_event(&header, &control, at);
                }
            }
        }
        self.tick_logged(tick.tick);
    }

    /// Write the rest (acknowledgements of ticks never finished, the summary), close the file
    /// and sync it to the disk; the first write error, if there was one.
    pub fn finish(mut self) -> Result<(), FlightLogError> {
        for i in 0..PENDING_EVENTS {
            if let Some((header, control)) = self.pending[i].take() {
                let at = self.seconds_per_tick * control.tick as f64;
                self.write_event(&header, &control, at);
            }
        }
        self.write_pending_metadata();
        let fail = |message: String| FlightLogError::Write { path: self.path.display().to_string(), message };
        if let Some(message) = self.error.take().or_else(|| self.syncer.stop()) {
            return Err(fail(message));
        }
        if let Some(writer) = self.writer.take() {
            let file = writer.finish().map_err(|e| fail(e.to_string()))?;
            file.sync_data().map_err(|e| fail(format!("cannot push it to the disk: {e}")))?;
        }
        Ok(())
    }
}
