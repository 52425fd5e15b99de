//! The monitor's work per finished tick: the deadline ledger's stages from the headers, the
//! miss classes (platform, host, runtime), the tracking error, the digests and the record.

use super::*;

/// The monitor's state between polls.
pub(super) struct Monitor {
    pub(super) ring: Vec<Slot>,
    pub(super) next_to_finish: u64,
    pub(super) ledger: Ledger,
    pub(super) tracking: TrackingMetrics,
    pub(super) truth_digest: Digest,
    pub(super) command_digest: Digest,
    pub(super) misses: u64,
    pub(super) platform_misses: u64,
    pub(super) host_misses: u64,
    pub(super) unexplained: Vec<UnexplainedMiss>,
    pub(super) miss_ticks: Vec<u64>,
    /// The host-noise probe on the plant's core, where it runs, and the gaps it handed over
    /// that later ticks may still need.
    pub(super) probe: Option<NoiseProbe>,
    pub(super) gaps: Vec<Gap>,
    pub(super) host_noise: HostNoiseFacts,
    /// The budget B of a tick (docs/architecture.md §5).
    pub(super) budget_ns: u64,
    /// The window of the last finished tick's chain ([`Monitor::chain_window`]).
    pub(super) previous_chain: (u64, u64),
    pub(super) dropped: Dropped,
    pub(super) position_error: f64,
    pub(super) trajectory: Option<csv::Writer<File>>,
    pub(super) trajectory_path: std::path::PathBuf,
    pub(super) histogram_path: std::path::PathBuf,
    pub(super) flight_log: Option<FlightLog>,
    /// (tick, generation) of the latest switches the plant acknowledged, in order.
    pub(super) activations: [(u64, u64); 8],
    pub(super) activation_count: usize,
    /// The newest tick whose sensors arrived.
    pub(super) latest_sensors_tick: u64,
    /// The command the plant applied last (held on a miss).
    pub(super) last_applied_command: Option<CommandMessage>,
    /// The plant's STOP (its tick is the number of ticks applied) with the last applied thrusts.
    pub(super) stop: Option<(Header, [f64; 4])>,
    /// The STOP came through the channels (not from the supervisor's notice).
    pub(super) stop_seen: bool,
    /// A restarted monitor begins at the first tick it sees.
    pub(super) waiting_for_first_tick: bool,
    pub(super) first_tick: u64,
    pub(super) segment: u32,
    /// The first error writing a record; nothing more is written after it.
    pub(super) record_error: Option<String>,
    /// The faults planned for the monitor itself, done as it finishes their ticks.
    pub(super) faults: FaultSchedule,
    /// Every planned fault of the flight, by tick, to log at its tick; the next one to log.
    pub(super) planned_faults: Vec<(String, Fault)>,
    pub(super) next_planned: usize,
    /// Where the supervisor writes each controller's setup and program.
    pub(super) run_dir: std::path::PathBuf,
    /// The generations whose record ([`ControllerInfo`]) the log has, each with whether a
    /// replay recomputes its commands (a built-in law, or a remote role's stand-in).
    pub(super) described: Vec<(u64, bool)>,
    /// The ledger by slice between the plant's pauses.
    pub(super) slices: Slices,
}

/// The file beside `controller-N.toml` naming what ran with it: a law, or `exec PATH ARGS`.
pub fn program_file(run_dir: &Path, generation: u64) -> std::path::PathBuf {
    run_dir.join(format!("controller-{generation}.program"))
}

/// The record of controller `generation` from the files the supervisor wrote before it started.
pub(super) fn controller_info(run_dir: &Path, generation: u64) -> ControllerInfo {
    let read = |path: std::path::PathBuf| {
        std::fs::read_to_string(&path).unwrap_or_else(|e| format!("unknown (cannot read {}: {e})", path.display()))
    };
    ControllerInfo {
        generation,
        program: read(program_file(run_dir, generation)),
        setup: read(run_dir.join(format!("controller-{generation}.toml"))),
    }
}

impl Monitor {
    pub(super) fn slot(&mut self, tick: u64) -> &mut Slot {
        let index = (tick % RING as u64) as usize;
        let held = self.ring[index];
        if held.tick != tick {
            // A tick RING ahead of one never finished (a monitor far behind): the old tick's
            // messages go to the log now rather than never.
            if held.tick != u64::MAX && held.tick >= self.next_to_finish {
                self.log_messages(&held, true);
            }
            self.ring[index] = Slot { tick, ..Slot::default() };
        }
        &mut self.ring[index]
    }

    /// Whether a message of `tick` goes to the log as it comes: its tick is finished already
    /// (it came later than the grace the monitor gives).
    pub(super) fn logs_on_arrival(&self, tick: u64) -> bool {
        tick < self.next_to_finish
    }

    /// A tick's messages into the flight log, in one order — sensors, truth, estimate, each
    /// generation's command — so that the log's chunks, which end at a tick's end, hold whole
    /// ticks and never overlap in time (docs/architecture.md §11). A generation's record goes
    /// first with its first command.
    ///
    /// Not `whole` (a finished tick between the log's samples, `[record] sample_every`): what a
    /// replay recomputes goes in as digests for the tick's ledger row instead — the truth, the
    /// estimate, and each command of a built-in law's generation. What it cannot recompute is
    /// logged all the same: an outside program's commands, a non-finite (refused) command, a
    /// generation past the row's bits.
    pub(super) fn log_messages(&mut self, slot: &Slot, whole: bool) -> TickDigests {
        let Some(log) = &mut self.flight_log else { return TickDigests::default() };
        let mut signals = SignalDigest::new(slot.tick);
        let mut truth_digest = None;
        if whole {
            if let Some((header, sensors)) = &slot.sensors {
                log.sensors(header, sensors);
            }
            if let Some((header, truth)) = &slot.truth {
                log.truth(header, truth);
            }
            if let Some((header, estimate)) = &slot.estimate {
                log.estimate(header, estimate);
            }
        } else {
            truth_digest = slot.truth.map(|(header, truth)| truth_digest_of(&truth.record(header.tick, header.sim_time)));
            if let Some((_, estimate)) = &slot.estimate {
                signals.estimate(&estimate.disturbance);
            }
        }
        let mut commands: [Option<(Header, CommandMessage)>; COMMAND_GENERATIONS] = slot.commands;
        commands.sort_by_key(|c| c.map_or(u64::MAX, |(h, _)| h.generation));
        for (header, command) in commands.iter().flatten() {
            let generation = header.generation;
            if !self.described.iter().any(|(g, _)| *g == generation) {
                let info = controller_info(&self.run_dir, generation);
                let recomputed = toml::from_str(&info.setup).ok().and_then(|setup| crate::replay::law_of(&info.program, &setup)).is_some();
                self.described.push((generation, recomputed));
                log.metadata(&controller_metadata(generation), info.to_entries());
            }
            let recomputed = self.described.iter().any(|&(g, recomputed)| g == generation && recomputed);
            let finite = command.thrusts.iter().chain(&command.filter_state).all(|v| v.is_finite());
            if !whole && recomputed && finite && generation <= SignalDigest::GENERATIONS {
                signals.command(generation, &command.thrusts, &command.filter_state);
            } else {
                log.command(header, command);
            }
        }
        signals.finish(truth_digest)
    }

    /// Every tick of `ticks` the monitor holds and will never finish, in tick order: nothing
    /// that came is left out of the log. At the flight's end, those from the next to finish on
    /// (a shadow's command for the STOP's tick, say); for a restarted monitor, those before the
    /// first tick it finishes.
    pub(super) fn log_held(&mut self, ticks: std::ops::Range<u64>) {
        let mut held: Vec<Slot> = self.ring.iter().filter(|s| s.tick != u64::MAX && ticks.contains(&s.tick)).copied().collect();
        held.sort_by_key(|s| s.tick);
        for slot in &held {
            self.log_messages(slot, true);
        }
    }

    /// Finish every tick whose successor's sensors (or the STOP) has arrived.
    pub(super) fn finish_ready(&mut self) {
        loop {
            let k = self.next_to_finish;
            if self.waiting_for_first_tick || self.stop.is_some_and(|(stop, _)| k >= stop.tick) {
                return;
            }
            let next = self.ring[((k + 1) % RING as u64) as usize];
            let after = if next.tick == k + 1 { next.sensors } else { None };
            // sensors[k+1] was dropped (realtime, a monitor that fell behind): once later ticks
            // are in, or the flight has ended, tick k is finished without what only it carried
            // (the miss flags, the thrusts applied over k) instead of never.
            let given_up = self.stop.is_some() || self.latest_sensors_tick > k + 1 + GRACE;
            let applied_over_k = match (after, self.stop) {
                (Some((header, sensors)), _) => Some((header, sensors.applied_thrusts)),
                (None, Some((stop, thrusts))) if stop.tick == k + 1 => Some((stop, thrusts)),
                (None, _) if given_up => Some((Header { tick: k + 1, ..Header::default() }, [f64::NAN; 4])),
                _ => None,
            };
            let Some((next_header, applied)) = applied_over_k else { return };
            let mut slot = self.ring[(k % RING as u64) as usize];
            slot.command = slot.command_of(self.active_generation_at(k));
            // A late estimate or command of a missed tick still arrives after sensors[k+1]:
            // give it GRACE ticks before counting it as dropped (the STOP ends the wait).
            let complete = slot.tick == k
                && slot.sensors.is_some()
                && slot.truth.is_some()
                && slot.estimate.is_some()
                && (slot.command.is_some() || !next_header.has(Flag::MissedPrevious));
            if !complete && self.stop.is_none() && self.latest_sensors_tick < k + GRACE {
                return;
            }
            if slot.tick == k && self.stop.is_none() && self.waits_for_probe(&slot) {
                return;
            }
            self.finish(k, if slot.tick == k { slot } else { Slot { tick: k, ..Slot::default() } }, &next_header, &applied);
            self.next_to_finish += 1;
        }
    }

    /// Log the planned faults due by tick `k` (a restarted monitor skips those before its
    /// first tick: the report has them).
    pub(super) fn log_planned_faults(&mut self, k: u64) {
        while let Some((role, fault)) = self.planned_faults.get(self.next_planned).cloned().filter(|(_, f)| f.tick <= k) {
            self.next_planned += 1;
            if fault.tick < self.first_tick {
                continue;
            }
            let (seconds, ticks) = match fault.action {
                FaultAction::Kill => (0.0, 0),
                FaultAction::Stop { ns } | FaultAction::Stall { ns } => (ns as f64 * 1e-9, 0),
                FaultAction::NonFinite { ticks } => (0.0, ticks.unwrap_or(0)),
            };
            if let Some(log) = &mut self.flight_log {
                log.fault(fault.tick, format!("fault: {} the {role}", fault.action.name()), seconds, ticks);
            }
        }
    }

    /// Note the first error writing a record; that record is closed (nothing more is written
    /// to it), and the monitor goes on with the others and its report.
    pub(super) fn record_failed(&mut self, what: &str, error: impl std::fmt::Display) {
        self.record_error.get_or_insert_with(|| format!("{what}: {error}"));
    }

    pub(super) fn finish(&mut self, k: u64, slot: Slot, next: &Header, applied: &[f64; 4]) {
        let whole = self.flight_log.as_ref().is_none_or(|log| log.holds_whole(k));
        let digests = self.log_messages(&slot, whole);
        self.log_planned_faults(k);
        self.faults.at_tick(k, false);
        let missed = next.has(Flag::MissedPrevious);
        self.ledger.begin_tick();
        self.dropped.sensors += u64::from(slot.sensors.is_none());
        self.dropped.truth += u64::from(slot.truth.is_none());
        self.dropped.estimate += u64::from(slot.estimate.is_none());
        // A missed command may simply never have been sent; that is a miss, not a drop.
        self.dropped.command += u64::from(slot.command.is_none() && !missed);
        if missed {
            self.misses += 1;
            self.miss_ticks.push(k);
        }
        self.command_digest.record_command(k, applied);
        let before_pause = self.slices.starts.contains(&(k + 1));
        record_stages(&mut self.ledger, &slot, next, missed, before_pause);
        let window = self.chain_window(&slot);
        let host_noise = window.as_ref().and_then(|w| self.host_noise_in(w));
        if let Some(time) = host_noise {
            self.ledger.record_duration(Stage::HostNoise, time.seen_ns);
        }
        let host_miss = missed
            && !next.has(Flag::PlatformMissPrevious)
            && window.as_ref().zip(host_noise).is_some_and(|(w, noise)| self.explained_by_host(&slot, w, noise));
        if missed {
            self.classify_miss(k, &slot, next.has(Flag::PlatformMissPrevious), host_miss, host_noise);
        }
        // On a miss the plant held command[k-1]: its references are what was tracked.
        let applied_command = if missed { self.last_applied_command } else { slot.command.map(|(_, c)| c) };
        self.last_applied_command = applied_command.or(self.last_applied_command);
        let tracked = self.track(k, &slot, applied_command, applied, whole);
        self.slices.finished(k, self.ledger.this_tick(), missed, next.has(Flag::PlatformMissPrevious), host_miss);
        if let Some(log) = &mut self.flight_log {
            log.finished_tick(&FinishedTick {
                tick: k,
                sim_time: slot.truth.map(|(h, _)| h.sim_time).or(slot.sensors.map(|(h, _)| h.sim_time)),
                missed,
                platform_miss: next.has(Flag::PlatformMissPrevious),
                host_miss,
                applied_generation: if missed { None } else { slot.command.map(|(h, _)| h.generation) },
                tracked,
                saturated: applied_command.is_some_and(|c| c.saturated != 0),
                latency_ns: self.ledger.this_tick(),
                digests,
            });
        }
    }

    /// Score tick `k` against the command that was applied (on a miss the held one, whose
    /// references were still what was tracked), log its reference, and write its trajectory row.
    /// Whether it was tracked (flown, and off the ground).
    pub(super) fn track(&mut self, k: u64, slot: &Slot, applied_command: Option<CommandMessage>, applied: &[f64; 4], whole: bool) -> bool {
        let Some((truth_header, truth)) = &slot.truth else { return false };
        let mut tracked = false;
        let state = State::from_array(&truth.state);
        // Before any command was applied (misses from tick 0) there is no reference to
        // score against: the row says so with NaN references.
        let command = applied_command.map_or(
            Command { position_reference: [f64::NAN; 3], yaw_reference: f64::NAN, attitude_reference: [f64::NAN; 2], ..Command::default() },
            |c| c.to_command(),
        );
        if applied_command.is_some() {
            if truth.on_ground == 0 || k == 0 {
                self.tracking.record(&state, &command);
                tracked = true;
            }
            self.position_error = tracking_errors(&state, &command)[6];
            if let Some(log) = self.flight_log.as_mut().filter(|_| whole) {
                log.reference(truth_header.sim_time, truth_header.publish_ns, &command.position_reference, command.yaw_reference);
            }
        }
        // An estimate that never came is written as NaN, so that every flown tick has its row.
        let estimate = slot.estimate.map_or([f64::NAN; 4], |(_, e)| e.disturbance);
        if let (Some(out), Some((_, sensors))) = (&mut self.trajectory, &slot.sensors) {
            let written = trajectory::write_row(
                out,
                &trajectory::Row {
                    time: truth_header.sim_time,
                    command: &command,
                    truth: &state,
                    measured: &State::from_array(&sensors.measured),
                    disturbance: &truth.disturbance,
                    estimate: &estimate,
                    applied,
                    ground_effect: truth.ground_effect,
                    touched_down: truth.on_ground != 0,
                },
            );
            if let Err(error) = written {
                self.trajectory = None;
                self.record_failed(&format!("cannot write {}", self.trajectory_path.display()), error);
            }
        }
        tracked
    }

    pub(super) fn truth_arrived(&mut self, header: &Header, truth: &Truth) {
        // The plant's own digest, over the same record.
        self.truth_digest.record_truth(&truth.record(header.tick, header.sim_time));
    }

    /// The generation whose commands the plant applied at tick `k`.
    pub(super) fn active_generation_at(&self, k: u64) -> u64 {
        self.activations[..self.activation_count].iter().rev().find(|(tick, _)| *tick <= k).map_or(FIRST_GENERATION, |(_, g)| *g)
    }

    pub(super) fn ack_arrived(&mut self, header: &Header, ack: &ControlAck) {
        let kind = ack.kind();
        if kind == Ok(AckKind::Paused) {
            self.slices.paused(ack.tick);
        }
        // A pause changes no tick's outcome: the flight log's events are those that do.
        let timing_only = matches!(kind, Ok(AckKind::Paused | AckKind::Resumed));
        if let Some(log) = self.flight_log.as_mut().filter(|_| !timing_only) {
            log.event(header, ack);
        }
        if ack.kind().is_ok_and(AckKind::activates) {
            // Only the latest switches matter to ticks still to finish: when full, the oldest
            // goes (a flight may swap any number of times).
            if self.activation_count == self.activations.len() {
                self.activations.rotate_left(1);
                self.activation_count -= 1;
            }
            self.activations[self.activation_count] = (ack.tick, ack.generation);
            self.activation_count += 1;
        }
    }

    /// The end of tick `slot`'s chain: [`chain_end`] in this monitor's ring.
    pub(super) fn chain_end(&self, slot: &Slot) -> Option<ChainEnd> {
        chain_end(&self.ring, slot, self.active_generation_at(slot.tick), self.latest_sensors_tick, self.budget_ns)
    }

    /// Whether tick `slot` must wait for the probe: the probe has not yet woken after the
    /// tick's chain, and it is not long overdue.
    pub(super) fn waits_for_probe(&self, slot: &Slot) -> bool {
        let (Some(probe), Some(chain)) = (&self.probe, self.chain_end(slot)) else { return false };
        probe.seen_until() < chain.end_ns && runtime::clock::monotonic_ns() < chain.end_ns + PROBE_PATIENCE_NS
    }

    /// Tick `slot`'s chain as the host noise is measured over (docs/architecture.md §5): from
    /// its scheduled wake-up — or, when the previous tick's chain was still running then, from
    /// where that one's began (the roles take ticks in order, so a tick queued behind a late
    /// one is late for the same cause) — to its [`Monitor::chain_end`].
    pub(super) fn chain_window(&mut self, slot: &Slot) -> Option<ChainWindow> {
        let window = ChainWindow::after(self.previous_chain, self.chain_end(slot)?);
        self.previous_chain = (window.start_ns, window.end_ns);
        Some(window)
    }

    /// The host noise within `window`: the probe's gaps there. None where no probe runs.
    pub(super) fn host_noise_in(&mut self, window: &ChainWindow) -> Option<HostTime> {
        let probe = self.probe.as_ref()?;
        probe.take(&mut self.gaps);
        let time = host_time(&self.gaps, (window.start_ns, window.end_ns));
        // Ticks finish in order and their windows start no earlier: gaps ended before this one
        // are done with.
        let done = self.gaps.partition_point(|g| g.to_ns <= window.start_ns);
        self.gaps.drain(..done);
        Some(time)
    }

    /// A miss is the host's when the chain, less the time the host held the core, would have
    /// met the deadline: the chain's end was measured (a command of the active generation came,
    /// for this tick or a later one), and the chain's own time — its window less the most the
    /// host can have held the core in it — fits between the window's start and the deadline.
    /// What is left unexplained is then the graph's own beyond doubt.
    pub(super) fn explained_by_host(&self, slot: &Slot, window: &ChainWindow, noise: HostTime) -> bool {
        let Some((sensors, _)) = slot.sensors else { return false };
        window.explained_by_host(sensors.scheduled_ns + self.budget_ns, noise.at_most_ns(self.host_noise.period_ns))
    }

    /// Count a miss by kind; an unexplained one is listed with its chain.
    pub(super) fn classify_miss(&mut self, k: u64, slot: &Slot, platform: bool, host: bool, host_noise: Option<HostTime>) {
        if platform {
            self.platform_misses += 1;
        } else if host {
            self.host_misses += 1;
        } else if self.unexplained.len() < UNEXPLAINED_LISTED {
            let at = |stage: Stage| self.ledger.this_tick()[stage.index()];
            let published = match (slot.sensors, slot.command) {
                (Some((s, _)), Some((c, _))) => c.publish_ns.saturating_sub(s.scheduled_ns),
                _ => 0,
            };
            self.unexplained.push(UnexplainedMiss {
                tick: k,
                plant_wake_lateness_ns: at(Stage::PlantWakeLateness),
                stage_plant_ns: at(Stage::StagePlant),
                hop_plant_to_observer_ns: at(Stage::HopPlantToObserver),
                stage_observer_ns: at(Stage::StageObserver),
                hop_observer_to_controller_ns: at(Stage::HopObserverToController),
                stage_controller_ns: at(Stage::StageController),
                command_published_after_ns: published,
                host_noise_ns: host_noise.map_or(0, |t| t.seen_ns),
            });
        }
    }

    /// Start the host-noise probe where it can measure (docs/architecture.md §5): a realtime
    /// flight whose pipeline runs under SCHED_FIFO (`probe`: the core and priority the
    /// supervisor chose for it). Otherwise say why not.
    pub(super) fn start_probe(&mut self, args: &RoleArgs, probe: Option<&RolePlacement>, period_ns: u64) {
        let why_not = match (args.mode, probe) {
            (Mode::Lockstep, _) => Some("a lockstep flight keeps no wall-clock deadline".to_string()),
            (_, None) => Some("the plant is not pinned under SCHED_FIFO below priority 99".to_string()),
            (_, Some(placement)) => match placement.core {
                None => Some("the plant is not pinned to a core".to_string()),
                Some(core) => match NoiseProbe::start(core, placement.priority, runtime::host_noise::DEFAULT_PERIOD_NS) {
                    Ok(started) => {
                        self.probe = Some(started);
                        self.host_noise.placement = Some(format!("core {core}, {}", placement.priority));
                        self.host_noise.period_ns = runtime::host_noise::DEFAULT_PERIOD_NS;
                        None
                    }
                    Err(error) => Some(error.to_string()),
                },
            },
        };
        self.budget_ns = budget_ns(period_ns);
        self.host_noise.measured = why_not.is_none();
        self.host_noise.why_not = why_not;
    }

    pub(super) fn status(&self) -> Status {
        Status {
            tick: self.next_to_finish,
            misses: self.misses,
            platform_misses: self.platform_misses,
            host_misses: self.host_misses,
            runtime_misses: self.misses - self.platform_misses - self.host_misses,
            end_to_end_p99_ns: self.ledger.histogram(Stage::EndToEnd).value_at_quantile(0.99),
            position_error: self.position_error,
        }
    }
}

/// The deadline ledger's stages of a finished tick from its messages' headers
/// (docs/architecture.md §5): the plant's wake-up lateness and stage, each hop and stage down
/// the chain, and — when the command was applied — end to end and data age from the plant's
/// receive stamp in `next` (the header of `sensors[k+1]`); the monitor's lag unless a pause
/// follows the tick (its lag would be the pause's length).
pub(super) fn record_stages(ledger: &mut Ledger, slot: &Slot, next: &Header, missed: bool, before_pause: bool) {
    if let Some((sensors, _)) = &slot.sensors {
        ledger.record(Stage::PlantWakeLateness, sensors.wake_ns, sensors.scheduled_ns);
        ledger.record(Stage::StagePlant, sensors.publish_ns, sensors.wake_ns);
        if !missed {
            ledger.record(Stage::EndToEnd, next.previous_receive_ns, sensors.publish_ns);
            ledger.record(Stage::DataAge, next.previous_receive_ns, sensors.wake_ns);
        }
        if let Some((estimate, _)) = &slot.estimate {
            ledger.record(Stage::HopPlantToObserver, estimate.receive_ns, sensors.publish_ns);
            ledger.record(Stage::StageObserver, estimate.publish_ns, estimate.receive_ns);
            if let Some((command, _)) = &slot.command {
                ledger.record(Stage::HopObserverToController, command.receive_ns, estimate.publish_ns);
            }
        }
    }
    if let Some((command, _)) = &slot.command {
        ledger.record(Stage::StageController, command.publish_ns, command.receive_ns);
        if !missed {
            ledger.record(Stage::HopControllerToPlant, next.previous_receive_ns, command.publish_ns);
        }
    }
    // The tick before a pause is finished only once sensors[k+1] comes after it: its lag
    // would be the pause's length, not the monitor's.
    if !before_pause {
        ledger.record(Stage::MonitorLag, runtime::clock::monotonic_ns(), slot.sensors.map_or(0, |(h, _)| h.publish_ns));
    }
}
