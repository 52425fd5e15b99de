//! The controller's endpoint: joining as a generation, warm-up, waiting for `estimate[k]` and
//! finding `sensors[k]`, leading or following, publishing, retirement, the report; and the
//! whole controller process around a step function.

use super::*;

/// What a controller steps on at tick k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerInput<S, E> {
    /// The header of `sensors[k]`: the tick and its simulated time.
    pub header: Header,
    /// When the controller received its inputs, CLOCK_MONOTONIC ns.
    pub receive_ns: u64,
    /// `sensors[k]`.
    pub sensors: S,
    /// `estimate[k]`.
    pub estimate: E,
    /// Whether this controller follows another (a shadow or a standby) at this tick: it should
    /// adopt the applied state from the sensors before it steps.
    pub following: bool,
    /// The parameters changed from this tick on (`kestrel set`), by index of the controller's
    /// table; usually none.
    pub parameters: Parameters,
}

/// A controller process's side of the protocol: it waits for `estimate[k]` (which follows
/// `sensors[k]`), finds `sensors[k]`, answers warm-up rounds, stops on the plant's STOP or on
/// the supervisor's request, knows whether it follows or leads, and publishes its command with
/// its generation.
pub struct ControllerEndpoint<S: Pod + Debug, E: Pod + Debug, C: Pod + Debug> {
    pub(super) args: RoleArgs,
    pub(super) following: bool,
    pub(super) sensors: Receiver<S>,
    pub(super) estimates: Receiver<E>,
    pub(super) commands: Sender<C>,
    pub(super) control: Receiver<ControlRequest>,
    pub(super) acks: Receiver<ControlAck>,
    pub(super) latest_sensors: Option<(Header, S)>,
    /// The last warm-up round answered.
    pub(super) warmups_answered: Option<u64>,
    pub(super) counts: SequenceCounts,
    pub(super) faults: FaultSchedule,
    /// Parameter changes told of, not yet due.
    pub(super) parameters: PendingParameters,
    pub(super) hot: Option<HotPath>,
    /// Where the supervisor sees which ticks it has answered.
    pub(super) progress: ProgressWriter,
    pub(super) _node: Node,
}

impl<S: Pod + Debug, E: Pod + Debug, C: Pod + Debug> ControllerEndpoint<S, E, C> {
    /// Join the run `args` names, as generation `args.generation`, and connect every port: a
    /// controller joining a running flight maps its writers' segments here, on the core it
    /// started on, before [`ControllerEndpoint::ready`] moves it to the real-time core.
    pub fn open(args: &RoleArgs) -> Result<Self, RoleError> {
        let namespace = crate::channel::Namespace::new(&args.run_id)?;
        let node = namespace.node(&format!("controller-{}", args.generation))?;
        let endpoint = Self {
            args: args.clone(),
            following: args.following,
            // Woken by estimate[k], which follows sensors[k]: sensors is only polled.
            sensors: node.polling_receiver(&sensors::<S>())?,
            estimates: node.receiver(&estimate::<E>())?,
            commands: node.sender(&command::<C>(), Delivery::of(args.mode))?,
            control: node.polling_receiver(&CONTROL)?,
            acks: node.polling_receiver(&CONTROL_ACK)?,
            latest_sensors: None,
            warmups_answered: None,
            counts: SequenceCounts::default(),
            faults: FaultSchedule::new(&args.faults),
            parameters: PendingParameters::default(),
            hot: None,
            progress: ProgressWriter::open(&node, ProgressOf::Controller(args.generation))?,
            _node: node,
        };
        endpoint.connect()?;
        Ok(endpoint)
    }

    /// This controller's generation.
    pub fn generation(&self) -> u64 {
        self.args.generation
    }

    pub(super) fn connect(&self) -> Result<(), IpcError> {
        self.commands.update_connections()?;
        self.estimates.update_connections()?;
        self.sensors.update_connections()?;
        self.control.update_connections()?;
        self.acks.update_connections()
    }

    /// Apply the placement on this thread, once the ports exist (so that their memory is
    /// locked too), and tell the supervisor it is ready (the `ready` line). Returns what was
    /// granted.
    pub fn ready(&mut self) -> Granted {
        let granted = self.apply_placement();
        say_ready(&granted);
        granted
    }

    /// [`ControllerEndpoint::ready`] without the `ready` line, for a caller that announces
    /// itself another way (a test running roles as threads).
    pub fn apply_placement(&mut self) -> Granted {
        placement::apply(&self.args.placement)
    }

    /// Whether the supervisor asked this generation to stop.
    pub(super) fn stop_requested(&self) -> Result<bool, IpcError> {
        while let Some((_, request)) = self.control.try_receive()? {
            if request.kind() == Ok(RequestKind::StopController) && request.generation == self.args.generation {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Wait for the next tick's inputs. `None`: the run is over for this controller (the
    /// plant's STOP, or the supervisor retired it — then it has already left the real-time
    /// core, so that its teardown does not delay the pipeline).
    pub fn next_tick(&mut self) -> Result<Option<ControllerInput<S, E>>, RoleError> {
        loop {
            if self.stop_requested()? {
                // Leave the real-time core and its priority before tearing down: unmapping and
                // freeing locked memory is kernel work that the pipeline on that core would
                // otherwise wait for.
                placement::leave_current_cores();
                return Ok(None);
            }
            while let Some((header, estimate)) = self.estimates.try_receive()? {
                if header.is_stop() {
                    return Ok(None);
                }
                if header.is_warmup() {
                    // Each round once: the plant sends a round again when its answer is slow,
                    // and a copy may come after the clock has started.
                    if self.warmups_answered.is_none_or(|last| header.tick > last) {
                        self.warmups_answered = Some(header.tick);
                        self.commands.send(Header { generation: self.args.generation, ..header }, C::zeroed())?;
                        // The polled ports too, whose first receive would otherwise map the
                        // plant's segments inside tick 0's deadline.
                        self.connect()?;
                    }
                    continue;
                }
                // The plant acknowledged a switch at tick k before it published sensors[k+1],
                // and a parameter set from tick k before sensors[k]: the ack is in its buffer
                // before the estimate of that tick is in ours.
                while let Some((_, ack)) = self.acks.try_receive()? {
                    if ack.kind().is_ok_and(AckKind::activates) && ack.generation == self.args.generation {
                        self.following = false;
                    }
                    self.parameters.take(&ack);
                }
                let Some((sensor_header, sensors)) = self.sensors_of(header.tick)? else {
                    self.counts.gaps += 1;
                    continue;
                };
                self.faults.at_tick(header.tick, !self.following);
                return Ok(Some(ControllerInput {
                    header: sensor_header,
                    receive_ns: monotonic_ns(),
                    sensors,
                    estimate,
                    following: self.following,
                    parameters: self.parameters.due(header.tick),
                }));
            }
            self.estimates.wait_for_input(self.args.wait, WaitLimit::Forever)?;
        }
    }

    /// `sensors[k]`, which the plant published before the observer could publish
    /// `estimate[k]`. Not always in this buffer yet: the plant writes a sample into its readers'
    /// buffers one after another, and under the normal scheduler (lockstep) it can be preempted
    /// between the observer's and this one, while the observer already answers. So it is
    /// waited for, yielding: in lockstep until it comes (lockstep delivers every sample), in
    /// realtime at most [`SENSORS_PATIENCE`] (a sample dropped is a gap). `None`: a gap. (A
    /// plant that dies mid-write ends the flight: the supervisor then ends this process.)
    pub(super) fn sensors_of(&mut self, tick: u64) -> Result<Option<(Header, S)>, IpcError> {
        // Read the clock only once the sample is found missing: the usual tick finds it at once.
        let mut patience_end = None;
        loop {
            while self.latest_sensors.is_none_or(|(h, _)| h.tick < tick) {
                match self.sensors.try_receive()? {
                    Some((h, _)) if h.is_warmup() => {}
                    Some(received) => self.latest_sensors = Some(received),
                    None => break,
                }
            }
            match self.latest_sensors {
                Some((h, sensors)) if h.tick == tick => return Ok(Some((h, sensors))),
                Some((h, _)) if h.tick > tick => return Ok(None),
                _ if self.args.mode != Mode::Lockstep
                    && monotonic_ns() >= *patience_end.get_or_insert_with(|| monotonic_ns() + SENSORS_PATIENCE.as_nanos() as u64) =>
                {
                    return Ok(None)
                }
                _ => std::thread::yield_now(),
            }
        }
    }

    /// Publish the command for `input`'s tick, with this generation, then connect newcomers in
    /// the slack.
    pub fn publish(&mut self, input: &ControllerInput<S, E>, mut command: C) -> Result<(), RoleError> {
        let header = Header { receive_ns: input.receive_ns, generation: self.args.generation, ..input.header };
        if self.faults.non_finite_at(header.tick) {
            // Every f64 of the command a NaN: a controller gone wrong, as the plant must refuse.
            bytemuck::bytes_of_mut(&mut command).fill(0xFF);
        }
        self.commands.send(header, command)?;
        self.progress.answered(header.tick);
        self.commands.update_connections()?;
        self.estimates.update_connections()?;
        self.hot.get_or_insert_with(HotPath::enter);
        Ok(())
    }

    /// The inputs that were not of the expected tick.
    pub fn counts(&self) -> SequenceCounts {
        self.counts
    }

    /// End: leave the per-tick path and print the final report (the sequence counts with the
    /// generation), which it returns.
    pub fn finish(mut self) -> ControllerReport {
        self.hot = None;
        let report = ControllerReport { generation: self.args.generation, counts: self.counts, pid: std::process::id() };
        say_report(&report);
        report
    }
}

/// Run this process as one controller generation of a flight around `step` (docs/architecture.md
/// §10): the whole protocol of a controller of one's own but its law. It prepares the process
/// (signals are the supervisor's; it dies with its supervisor), reads the protocol's flags, calls
/// `build` with them and the program's own arguments before it joins (nothing slow may happen
/// once the flight counts on it), joins the flight's shared memory as its generation, takes the
/// placement it was given and says `ready`, answers every tick with `step`'s command, and gives
/// its final report when the plant's STOP or the supervisor's retirement ends it. The exit code:
/// success at the flight's end; 2, with one line on stderr naming `program`, if it could not
/// start or lost its ports.
pub fn run_controller_process<S, E, C, T>(
    program: &str,
    build: impl FnOnce(&RoleArgs, &[String]) -> Result<T, Box<dyn std::error::Error>>,
    mut step: impl FnMut(&mut T, &ControllerInput<S, E>) -> C,
) -> std::process::ExitCode
where
    S: Pod + Debug,
    E: Pod + Debug,
    C: Pod + Debug,
{
    std::process::ExitCode::from(run_fallible_controller_process(program, std::env::args().skip(1), build, |state, input| {
        Ok(step(state, input))
    }))
}

/// [`run_controller_process`] for a step that can fail (a law in another language that raises),
/// with the protocol's flags and the program's own arguments in `arguments` (a Python program's
/// `sys.argv[1:]`). A step's failure ends the process before its flight does: a `failed` line
/// with the error's text goes to the supervisor, which puts it in the report as the process's
/// own last words and handles the death (failover to a standby, or hold and the safe command),
/// and the exit code is [`STEP_FAILED`]. Returns the process's exit code (0, 2 or
/// [`STEP_FAILED`]), for a caller that ends the process its own way (an interpreter).
pub fn run_fallible_controller_process<S, E, C, T>(
    program: &str,
    arguments: impl IntoIterator<Item = String>,
    build: impl FnOnce(&RoleArgs, &[String]) -> Result<T, Box<dyn std::error::Error>>,
    mut step: impl FnMut(&mut T, &ControllerInput<S, E>) -> Result<C, StepFailed>,
) -> u8
where
    S: Pod + Debug,
    E: Pod + Debug,
    C: Pod + Debug,
{
    let run = || -> Result<Result<(), StepFailed>, Box<dyn std::error::Error>> {
        crate::role::prepare_role_process();
        let (args, own) = RoleArgs::parse(arguments)?;
        let mut state = build(&args, &own)?;
        let mut endpoint = ControllerEndpoint::<S, E, C>::open(&args)?;
        endpoint.ready();
        while let Some(input) = endpoint.next_tick()? {
            let command = match step(&mut state, &input) {
                Ok(command) => command,
                // Off the real-time core before the text is written and the process ends.
                Err(failed) => {
                    placement::leave_current_cores();
                    return Ok(Err(failed));
                }
            };
            endpoint.publish(&input, command)?;
        }
        endpoint.finish();
        Ok(Ok(()))
    };
    match run() {
        Ok(Ok(())) => 0,
        Ok(Err(StepFailed(text))) => {
            crate::role::say_failed(&text);
            eprintln!("{program}: its step failed: {text}");
            STEP_FAILED
        }
        Err(error) => {
            // The supervisor shows a role's stderr: one line says what went wrong.
            crate::role::say_failed(&error.to_string());
            eprintln!("{program}: {error}");
            2
        }
    }
}

/// A controller's step that failed, with what to tell of it (a traceback's last lines).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepFailed(pub String);

/// The exit code of a controller process whose step failed mid-flight
/// ([`run_fallible_controller_process`]); 2 is one that could not start or lost its ports.
pub const STEP_FAILED: u8 = 3;

/// What a controller process reports at its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ControllerReport {
    /// Its generation.
    pub generation: u64,
    /// Inputs not of the expected tick.
    #[serde(flatten)]
    pub counts: SequenceCounts,
    /// Its process id.
    pub pid: u32,
}
