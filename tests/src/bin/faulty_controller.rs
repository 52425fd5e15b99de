//! A controller process that goes wrong, built like any controller of one's own on the
//! runtime's protocol: the test fixture for what the runtime must survive.
//!
//! - no arguments of its own: it sends only non-finite commands (what the plant must refuse: a
//!   shadow that sends NaN is rolled back at once; an active one's commands are refused and
//!   counted);
//! - `--block-at TICK`: it flies Kestrel's PD law, and at tick TICK blocks in a system call for
//!   good (a futex wait nothing wakes, as a deadlock leaves a process), answering nothing: not
//!   stopped, using no CPU, what a lockstep flight must not wait for forever;
//! - `--bad-report`: it flies Kestrel's PD law, and ends with a report line that is not a
//!   controller's report (what the supervisor must refuse, naming the role and showing the text).

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::{ControllerSetup, LawKind};
use runtime::pipeline::ControllerEndpoint;
use runtime::role::RoleArgs;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    runtime::role::prepare_role_process();
    let (args, own) = RoleArgs::from_env()?;
    // PD flies in every mode but the first, which sends only non-finite commands.
    let (flies_pd, block_at, bad_report) = match own.as_slice() {
        [] => (false, None, false),
        [flag, tick] if flag == "--block-at" => (true, Some(tick.parse::<u64>().map_err(|e| format!("--block-at {tick:?}: {e}"))?), false),
        [flag] if flag == "--bad-report" => (true, None, true),
        other => return Err(format!("faulty_controller takes nothing, --block-at TICK or --bad-report, not {other:?}").into()),
    };
    let mut controller =
        flies_pd.then(|| ControllerSetup::from_file(&args.config).map(|setup| setup.controller_with(LawKind::Pd))).transpose()?;
    let mut endpoint = ControllerEndpoint::<Sensors, Estimate, CommandMessage>::open(&args)?;
    endpoint.ready();
    while let Some(input) = endpoint.next_tick()? {
        let command = match (&mut controller, block_at) {
            (Some(_), Some(tick)) if input.header.tick >= tick => loop {
                // Parked for good: nothing unparks this thread.
                std::thread::park();
            },
            (Some(controller), _) => {
                controller.answer(input.header.tick, input.following, input.header.sim_time, &input.sensors, &input.estimate.disturbance)
            }
            (None, _) => CommandMessage { thrusts: [f64::NAN; 4], ..CommandMessage::default() },
        };
        endpoint.publish(&input, command)?;
    }
    if bad_report {
        // The protocol's word, then what no controller report is.
        println!("report {{\"generation\": \"first\"}}");
    } else {
        endpoint.finish();
    }
    Ok(())
}
