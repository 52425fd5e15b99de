//! The plant's endpoint: the clock and the deadline, the supervisor's requests, collecting
//! the commands into the inbox, switches, pauses, acknowledgements and the stop.

use super::*;

/// When the plant woke for a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Wake {
    /// The tick.
    pub tick: u64,
    /// When it should have woken (0 in lockstep).
    pub scheduled_ns: u64,
    /// When it woke.
    pub wake_ns: u64,
    /// The command deadline of the tick (0 in lockstep).
    pub deadline_ns: u64,
}

impl Wake {
    /// The plant itself woke after the budget: no controller had its chance (a platform miss).
    pub fn late(&self) -> bool {
        self.deadline_ns != 0 && self.wake_ns > self.deadline_ns
    }
}

/// Requests the plant keeps from before its clock starts (the warm-up reads `control` for a
/// stop): a parameter set's changes and a few more.
pub const EARLY_REQUESTS: usize = 64;

/// What the supervisor asked of the plant before a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Requests {
    /// Stop the clock.
    pub stop: bool,
}

/// The plant process's side of the protocol: the clock, the control requests, the command
/// inbox fed by tick and deadline, the acknowledgements, the warm-up and the STOP. Generic over
/// the sensors `S` it publishes and the commands `C` it applies.
pub struct PlantEndpoint<S: Pod + Debug, C: Pod + Debug + Default> {
    pub(super) args: RoleArgs,
    pub(super) period_ns: u64,
    pub(super) start_ns: u64,
    pub(super) sensors: Sender<S>,
    pub(super) commands: Receiver<C>,
    pub(super) control: Receiver<ControlRequest>,
    pub(super) acks: Sender<ControlAck>,
    pub(super) tick: TickWriter,
    /// The supervisor asked for the stop.
    pub(super) stop: bool,
    /// The supervisor said every other process of the start-up is ready (`StartClock`).
    pub(super) start: bool,
    /// Lockstep: the supervisor holds the clock while a controller joins.
    pub(super) held: bool,
    /// Pause before every tick that is a multiple of this (0: never), until `Resume`.
    pub(super) pause_every: u64,
    /// A `Resume` has come since the last pause began.
    pub(super) resume: bool,
    /// Lockstep no faster than real time ([`PlantEndpoint::paced`]).
    pub(super) paced: bool,
    /// Pauses so far, and how long they held, ns.
    pub(super) pauses: u64,
    pub(super) paused_ns: u64,
    pub(super) faults: FaultSchedule,
    /// The parameter set being gathered (`kestrel set`).
    pub(super) parameters: ParameterBatch,
    /// A recording's `ParameterSet` acknowledgements, in tick order, and how many are sent
    /// ([`PlantEndpoint::replay_parameters`]).
    pub(super) replayed_parameters: Vec<ControlAck>,
    pub(super) next_replayed: usize,
    /// Requests that came before the clock started, for tick 0, and whether more came.
    pub(super) early: [ControlRequest; EARLY_REQUESTS],
    pub(super) early_len: usize,
    pub(super) early_overflow: bool,
    pub(super) hot: Option<HotPath>,
    pub(super) node: Node,
}

impl<S: Pod + Debug, C: Pod + Debug + Default> PlantEndpoint<S, C> {
    /// Join the run `args` names; a tick lasts `period_ns`.
    pub fn open(args: &RoleArgs, period_ns: u64) -> Result<Self, RoleError> {
        let node = crate::channel::Namespace::new(&args.run_id)?.node("plant")?;
        crate::clock::set_minimal_timer_slack();
        Ok(Self {
            args: args.clone(),
            period_ns,
            start_ns: 0,
            sensors: node.sender(&sensors::<S>(), Delivery::of(args.mode))?,
            commands: node.receiver(&command::<C>())?,
            // Waiting: a paused plant sleeps on it; otherwise it is only polled, once a tick.
            control: node.receiver(&CONTROL)?,
            acks: node.sender(&CONTROL_ACK, Delivery::Lossy)?,
            tick: TickWriter::open(&node)?,
            stop: false,
            start: false,
            held: false,
            pause_every: 0,
            resume: false,
            paced: false,
            pauses: 0,
            paused_ns: 0,
            faults: FaultSchedule::new(&args.faults),
            parameters: ParameterBatch::default(),
            replayed_parameters: Vec::new(),
            next_replayed: 0,
            early: [ControlRequest::default(); EARLY_REQUESTS],
            early_len: 0,
            early_overflow: false,
            hot: None,
            node,
        })
    }

    /// Pause before tick 0 and every `ticks` ticks after it (0: never), each time until the
    /// supervisor's `Resume` (docs/architecture.md §5: the bench's interleaved slices). Set
    /// before the clock starts, like a scheduled switch, so that no message races the loop and
    /// the slices are exact in every mode.
    pub fn pause_every(&mut self, ticks: u64) {
        self.pause_every = ticks;
    }

    /// Lockstep: wake for each tick no earlier than its time on the clock (t0 + k P), so that the
    /// flight goes no faster than real time (a viewer follows it live); each tick still waits
    /// for its command. Nothing a tick computes changes: only when it starts.
    pub fn paced(&mut self, on: bool) {
        self.paced = on;
    }

    /// A recording played (`kestrel replay --open-loop --exec`): acknowledge each of `acks` (the
    /// flight's `ParameterSet`s, as its log holds them) before its tick's sensors, as the
    /// flight's plant did, so that the controllers apply the changes at the ticks they flew
    /// them. Set before the clock starts; sorted here by tick, each tick's in the order given.
    pub fn replay_parameters(&mut self, mut acks: Vec<ControlAck>) {
        acks.sort_by_key(|a| a.tick);
        self.replayed_parameters = acks;
        self.next_replayed = 0;
    }

    /// The pauses held so far, and how long they held in all, ns.
    pub fn pauses(&self) -> (u64, u64) {
        (self.pauses, self.paused_ns)
    }

    /// The run's node, for the application's own channels (the monitor's `truth`).
    pub fn node(&self) -> &Node {
        &self.node
    }

    /// Whether the plant waits for every command.
    pub fn lockstep(&self) -> bool {
        self.args.mode == Mode::Lockstep
    }

    /// Apply the placement on this thread, once the ports exist, and tell the supervisor it is
    /// ready (the `ready` line). Returns what was granted.
    pub fn ready(&mut self) -> Granted {
        let granted = self.apply_placement();
        say_ready(&granted);
        granted
    }

    /// `ready` without the `ready` line, for a caller that announces itself another way.
    pub fn apply_placement(&mut self) -> Granted {
        placement::apply(&self.args.placement)
    }

    /// Connect every port to processes that came or went: before the clock starts, so that
    /// tick 0 maps no one's memory, and in each tick's slack before the next wake (a controller
    /// joining or leaving mid-flight), so that no deadline pays for it.
    pub fn connect(&self) -> Result<(), IpcError> {
        self.sensors.update_connections()?;
        self.acks.update_connections()?;
        self.commands.update_connections()?;
        self.control.update_connections()
    }

    /// Wait for the supervisor's `StartClock`: the plant starts with the other processes of the
    /// start-up, and its ports open and its placement applied (its `ready` line said), it
    /// waits until every other one is ready too — subscribed to what it reads, the monitor
    /// among them, so that tick 0 is everyone's — before its warm-up. It sleeps on `control`'s
    /// wake-ups (the supervisor notifies with every request), looking at its requests at least
    /// every [`PAUSE_WAIT`] in case a wake-up was lost. No deadline of its own: the supervisor
    /// judges each process's readiness at its own deadline (a role on another host has its
    /// join time) and stops the plant, or kills it, if the start-up fails; the plant dies with
    /// the supervisor. False: the supervisor asked for the stop first.
    pub fn wait_for_start(&mut self) -> Result<bool, RoleError> {
        self.control.drain_wakeups()?;
        self.stop_requested()?;
        while !self.start && !self.stop {
            self.control.wait(Some(PAUSE_WAIT))?;
            self.stop_requested()?;
        }
        Ok(!self.stop)
    }

    /// Send warm-up sensors through the chain and wait for each warm-up command: the whole
    /// graph is connected before the clock starts. Each role updates all its ports' connections
    /// while it answers, so that tick 0 maps nothing. False: the supervisor asked for the stop
    /// meanwhile (the flight ends before its first tick).
    pub fn warm_up(&mut self) -> Result<bool, RoleError> {
        let started = monotonic_ns();
        for round in 0..WARMUP_ROUNDS {
            let mut sent_ns = 0;
            'wait: loop {
                // A peer that connected after the last send never saw it: send the round again
                // until it is answered (a late answer to an earlier send is ignored below).
                if monotonic_ns() - sent_ns >= WARMUP_RESEND.as_nanos() as u64 {
                    self.sensors.update_connections()?;
                    self.sensors.send(Header::warmup(round), S::zeroed())?;
                    sent_ns = monotonic_ns();
                }
                while let Some((header, _)) = self.commands.try_receive()? {
                    if header.is_warmup() && header.tick == round {
                        break 'wait;
                    }
                }
                if self.stop_requested()? {
                    return Ok(false);
                }
                self.commands.wait_for_input(self.args.wait, WaitLimit::For(WARMUP_RESEND))?;
                if monotonic_ns() - started >= WARMUP_WATCHDOG.as_nanos() as u64 {
                    return Err(RoleError::Watchdog { what: "warm-up command", tick: round, seconds: WARMUP_WATCHDOG.as_secs() });
                }
            }
        }
        self.connect()?;
        // The clock starts two periods from now (time for every role to be back asleep), at the
        // phase every periodic clock of a flight shares.
        self.start_ns = periodic_start_ns(monotonic_ns() + 2 * self.period_ns, self.period_ns);
        Ok(true)
    }

    /// Whether a STOP is among the requests waiting; a `StartClock` is taken too. Before the
    /// clock starts every other request is kept for tick 0's [`PlantEndpoint::take_requests`]
    /// (a parameter set the supervisor sent as the clock started, say), up to
    /// [`EARLY_REQUESTS`]; one more is refused then, as any request the plant cannot take.
    pub(super) fn stop_requested(&mut self) -> Result<bool, IpcError> {
        while let Some((_, request)) = self.control.try_receive()? {
            if request.kind() == Ok(RequestKind::Stop) {
                self.stop = true;
            } else if request.kind() == Ok(RequestKind::StartClock) {
                self.start = true;
            } else if self.early_len < EARLY_REQUESTS {
                self.early[self.early_len] = request;
                self.early_len += 1;
            } else {
                self.early_overflow = true;
            }
        }
        Ok(self.stop)
    }

    /// Acknowledge `ack` to the supervisor, the controllers and the monitor.
    pub fn ack(&self, tick: u64, ack: ControlAck) -> Result<(), RoleError> {
        self.acks.send(Header { tick, ..Header::default() }, ack)?;
        Ok(())
    }

    /// Take the supervisor's requests (a shared-memory read, no syscall) into the inbox before
    /// `tick` begins, acknowledging each. Returns whether the flight is to stop (now or at an
    /// earlier call).
    pub fn take_requests(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<Requests, RoleError> {
        while let Some(&ack) = self.replayed_parameters.get(self.next_replayed).filter(|a| a.tick <= tick) {
            self.ack(tick, ack)?;
            self.next_replayed += 1;
        }
        if self.early_len > 0 || self.early_overflow {
            let early = std::mem::take(&mut self.early_len);
            for i in 0..early {
                let request = self.early[i];
                self.take_request(inbox, tick, request)?;
            }
            if std::mem::take(&mut self.early_overflow) {
                self.ack(tick, ControlAck::new(AckKind::Refused, 0, tick))?;
            }
        }
        while let Some((_, request)) = self.control.try_receive()? {
            self.take_request(inbox, tick, request)?;
        }
        Ok(Requests { stop: self.stop })
    }

    /// One request of the supervisor's, before `tick` begins, acknowledged.
    fn take_request(&mut self, inbox: &mut Inbox<C>, tick: u64, request: ControlRequest) -> Result<(), RoleError> {
        let answer = match request.kind() {
            Ok(RequestKind::Stop) => {
                self.stop = true;
                None
            }
            Ok(RequestKind::SwapAt) => match inbox.schedule(&request, tick) {
                Ok(Some(switch_tick)) => Some(ControlAck::new(AckKind::Scheduled, request.generation, switch_tick)),
                // Acknowledged once the shadow is ready and its tick is named.
                Ok(None) => None,
                Err(_) => Some(ControlAck::new(AckKind::Refused, request.generation, tick)),
            },
            Ok(RequestKind::ControllerLost) => {
                // An unknown way of being lost is the final one: nothing is waited for.
                inbox.controller_lost(request.generation, Loss::try_from(request.count).unwrap_or(Loss::Died));
                None
            }
            Ok(RequestKind::ControllerBack) => {
                inbox.controller_back(request.generation);
                None
            }
            Ok(RequestKind::HoldClock) => {
                self.held = true;
                None
            }
            Ok(RequestKind::ReleaseClock) => {
                self.held = false;
                None
            }
            Ok(RequestKind::Resume) => {
                self.resume = true;
                None
            }
            Ok(RequestKind::SetParameter) => {
                self.parameters.add(&request);
                None
            }
            // The whole set from this tick: each change acknowledged before sensors[tick]
            // goes out, so every controller holds it before it steps the tick.
            Ok(RequestKind::ApplyParameters) => {
                for ack in std::mem::take(&mut self.parameters).apply(&request, tick) {
                    self.ack(tick, ack)?;
                }
                None
            }
            Ok(RequestKind::SetStandby) => Some(match inbox.set_standby(request.generation) {
                Ok(()) => ControlAck::new(AckKind::StandbySet, request.generation, tick),
                Err(_) => ControlAck::new(AckKind::Refused, request.generation, tick),
            }),
            // Another generation's stop, the plant's own notice, or a code of no kind: not
            // the plant's; a start of the clock once it runs: nothing to do.
            Ok(RequestKind::StopController | RequestKind::FlightEnded | RequestKind::StartClock) | Err(_) => None,
        };
        if let Some(answer) = answer {
            self.ack(tick, answer)?;
        }
        Ok(())
    }

    /// Lockstep, before `tick`: wait while the supervisor holds the clock (a controller is
    /// joining: it must connect while nothing is in flight, since a backlog of ticks in its
    /// buffers would turn back-pressure into a cycle of full buffers) or the active
    /// controller's replacement is starting (so that it sees this tick's inputs, and the
    /// failover tick is fixed by the rules). Then connect to whoever joined. Realtime never
    /// waits: its clock goes on, and its writers drop rather than wait.
    ///
    /// Before that, in every mode: a pause due at `tick` ([`PlantEndpoint::pause_every`]).
    pub fn hold(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<Requests, RoleError> {
        if self.pause_every > 0 && tick.is_multiple_of(self.pause_every) && !self.stop {
            self.pause(inbox, tick)?;
        }
        let waiting = |plant: &Self, inbox: &Inbox<C>| plant.lockstep() && !plant.stop && (plant.held || inbox.awaiting_replacement());
        if !waiting(self, inbox) {
            return Ok(Requests { stop: self.stop });
        }
        while waiting(self, inbox) {
            std::thread::sleep(POLL_SLICE);
            self.take_requests(inbox, tick)?;
        }
        self.connect()?;
        Ok(Requests { stop: self.stop })
    }

    /// A cooperative pause at a tick boundary: tick `tick - 1` is done, `tick` not begun. The
    /// plant acknowledges `Paused`, then sleeps on `control`'s wake-ups (at most [`PAUSE_WAIT`]
    /// at a time), taking the supervisor's requests, until its `Resume` (or a stop). Nothing
    /// else notices: no tick passes, so no deadline is missed, no controller misses a command,
    /// no failover counts; the other roles wait for `sensors` as between any two ticks. In realtime the clock is
    /// then re-anchored, `tick` due two periods after the resume as tick 0 is after the
    /// warm-up, so that the pause is no lateness of the next wake-up. Allocation-free: the
    /// acknowledgements are fixed-size sends, the requests shared-memory reads.
    pub(super) fn pause(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<(), RoleError> {
        let began_ns = monotonic_ns();
        self.pauses += 1;
        self.resume = false;
        self.ack(tick, ControlAck { count: self.pauses, ..ControlAck::new(AckKind::Paused, 0, tick) })?;
        // The requests before the pause have notified too: their wake-ups go now, so that the
        // wait below sleeps until the next request.
        self.control.drain_wakeups()?;
        self.take_requests(inbox, tick)?;
        while !self.resume && !self.stop {
            self.control.wait(Some(PAUSE_WAIT))?;
            self.take_requests(inbox, tick)?;
        }
        self.resume = false;
        // Whoever came or went meanwhile is connected now, not in the next tick's deadline.
        self.connect()?;
        let resumed_ns = monotonic_ns();
        self.paused_ns += resumed_ns - began_ns;
        if !self.lockstep() {
            // start + tick P = now + 2 P (at the shared phase); now exceeds tick P, which the
            // flight has lived through.
            self.start_ns = periodic_start_ns(resumed_ns + 2 * self.period_ns, self.period_ns) - tick * self.period_ns;
        }
        let held_us = (resumed_ns - began_ns) / 1000;
        self.ack(tick, ControlAck { count: held_us, ..ControlAck::new(AckKind::Resumed, 0, tick) })?;
        Ok(())
    }

    /// Wait for `tick`: in realtime sleep to its absolute deadline; in lockstep go on at once.
    /// The tick board says the plant is there; a fault of the plant's due at the tick happens
    /// then.
    pub fn wake(&mut self, tick: u64) -> Wake {
        if self.lockstep() {
            if self.paced {
                sleep_until_ns(self.start_ns + tick * self.period_ns);
            }
            self.tick.set(tick);
            self.faults.at_tick(tick, false);
            return Wake { tick, scheduled_ns: 0, wake_ns: monotonic_ns(), deadline_ns: 0 };
        }
        let scheduled_ns = self.start_ns + tick * self.period_ns;
        sleep_until_ns(scheduled_ns);
        self.tick.set(tick);
        self.faults.at_tick(tick, false);
        let wake_ns = monotonic_ns();
        Wake { tick, scheduled_ns, wake_ns, deadline_ns: scheduled_ns + budget_ns(self.period_ns) }
    }

    /// Publish `sensors[k]` with `header`.
    pub fn publish(&self, header: Header, sensors: S) -> Result<(), RoleError> {
        self.sensors.send(header, sensors)?;
        if !header.is_warmup() {
            self.tick.published(header.tick);
        }
        Ok(())
    }

    /// Receive until the inbox has what the tick waits for ([`Inbox::complete`]). Realtime
    /// sleeps on the doorbell until the deadline and leaves a miss to the caller.
    /// Lockstep waits as long as it takes, looking at the supervisor's requests every
    /// [`POLL_SLICE`]: a slow process is waited for, and the tick ends early only on what the
    /// supervisor reports (a controller lost, a stop). Returns whether the flight is to stop.
    pub fn collect(&mut self, inbox: &mut Inbox<C>, wake: &Wake) -> Result<Requests, RoleError> {
        let lockstep = self.lockstep();
        let (start_ns, period_ns) = (self.start_ns, self.period_ns);
        let deadline_of = |k: u64| start_ns + k * period_ns + budget_ns(period_ns);
        loop {
            while let Some((header, command)) = self.commands.try_receive()? {
                let on_time = lockstep || header.publish_ns <= deadline_of(header.tick);
                inbox.receive(&header, &command, on_time);
            }
            if inbox.complete() {
                return Ok(Requests { stop: self.stop });
            }
            if !lockstep {
                if monotonic_ns() >= wake.deadline_ns {
                    return Ok(Requests { stop: self.stop });
                }
                self.commands.wait_for_input(self.args.wait, WaitLimit::UntilNs(wake.deadline_ns))?;
                continue;
            }
            // Requests taken now are about the ticks after this one.
            if self.take_requests(inbox, wake.tick + 1)?.stop {
                return Ok(Requests { stop: true });
            }
            self.commands.wait_for_input(self.args.wait, WaitLimit::For(POLL_SLICE))?;
        }
    }

    /// After [`PlantEndpoint::collect`]: acknowledge a shadow that just became ready, and
    /// decide a switch due at this tick, acknowledging it. Returns the decision.
    pub fn decide(&mut self, inbox: &mut Inbox<C>, tick: u64) -> Result<Option<SwapDecision>, RoleError> {
        if let Some((generation, switch_tick)) = inbox.take_newly_scheduled() {
            self.ack(tick, ControlAck::new(AckKind::Scheduled, generation, switch_tick))?;
        }
        if !inbox.switching() {
            return Ok(None);
        }
        let Some((_, decision)) = inbox.decide() else { return Ok(None) };
        let ack = ControlAck {
            kind: decision.outcome.code(),
            generation: decision.generation,
            tick: decision.tick,
            value: decision.max_difference,
            count: decision.consecutive,
        };
        self.ack(tick, ack)?;
        Ok(Some(decision))
    }

    /// The tick's work is done: connect newcomers in the slack, and from the first tick on,
    /// mark the per-tick path.
    pub fn end_tick(&mut self) -> Result<(), RoleError> {
        self.connect()?;
        self.hot.get_or_insert_with(HotPath::enter);
        Ok(())
    }

    /// The run is over after `ticks` ticks: leave the per-tick path and send the STOP down the
    /// chain with the last `sensors` (the inputs applied over the last step). Then keep the
    /// ports until every controller has closed its end of `command` (or [`END_LINGER`] has
    /// passed): a controller still working through its last ticks must not see the plant's ports
    /// vanish, which would make it rebuild its connections inside its per-tick path.
    pub fn stop(&mut self, header: Header, last: S) -> Result<(), RoleError> {
        self.hot = None;
        self.sensors.send(header.with(Flag::Stop), last)?;
        let until = monotonic_ns() + END_LINGER.as_nanos() as u64;
        while self.commands.writers() > 0 && monotonic_ns() < until {
            while self.commands.try_receive()?.is_some() {}
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(())
    }
}
