//! The monitor's work per finished tick: its timing from the headers ([`TickTiming`]: the
//! deadline ledger's stages, the miss classes), the tracking error, the digests and the record.

use super::*;

/// The monitor's state between polls.
pub(super) struct Monitor {
    pub(super) ring: Vec<Slot>,
    pub(super) next_to_finish: u64,
    /// The ledger, the misses by class, the host-noise probe and the slices between pauses.
    pub(super) timing: TickTiming,
    pub(super) tracking: TrackingMetrics,
    pub(super) truth_digest: Digest,
    pub(super) command_digest: Digest,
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
            if slot.tick == k && self.stop.is_none() && self.timing.waits_for_probe(|| self.chain_end(&slot)) {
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
        let outcome = self.timing.finish_tick(&slot.headers(), next, self.chain_end(&slot));
        let missed = outcome.missed;
        self.dropped.sensors += u64::from(slot.sensors.is_none());
        self.dropped.truth += u64::from(slot.truth.is_none());
        self.dropped.estimate += u64::from(slot.estimate.is_none());
        // A missed command may simply never have been sent; that is a miss, not a drop.
        self.dropped.command += u64::from(slot.command.is_none() && !missed);
        self.command_digest.record_command(k, applied);
        // On a miss the plant held command[k-1]: its references are what was tracked.
        let applied_command = if missed { self.last_applied_command } else { slot.command.map(|(_, c)| c) };
        self.last_applied_command = applied_command.or(self.last_applied_command);
        let tracked = self.track(k, &slot, applied_command, applied, whole);
        if let Some(log) = &mut self.flight_log {
            log.finished_tick(&FinishedTick {
                tick: k,
                sim_time: slot.truth.map(|(h, _)| h.sim_time).or(slot.sensors.map(|(h, _)| h.sim_time)),
                missed,
                safe_command: missed && next.has(Flag::SafeCommandPrevious),
                platform_miss: outcome.platform_miss,
                host_miss: outcome.host_miss,
                applied_generation: if missed { None } else { slot.command.map(|(h, _)| h.generation) },
                tracked,
                saturated: applied_command.is_some_and(|c| c.saturated != 0),
                latency_ns: self.timing.ledger().this_tick(),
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
            self.timing.paused(ack.tick);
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
        chain_end(&self.ring, slot, self.active_generation_at(slot.tick), self.latest_sensors_tick, self.timing.budget_ns())
    }

    pub(super) fn status(&self) -> Status {
        Status {
            tick: self.next_to_finish,
            misses: self.timing.misses(),
            platform_misses: self.timing.platform_misses(),
            host_misses: self.timing.host_misses(),
            runtime_misses: self.timing.runtime_misses(),
            end_to_end_p99_ns: self.timing.ledger().histogram(Stage::EndToEnd).value_at_quantile(0.99),
            position_error: self.position_error,
        }
    }
}
