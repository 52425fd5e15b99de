//! A controller process that sends only non-finite commands, built like any controller of
//! one's own on the runtime's protocol: the test fixture for what the plant refuses (a shadow
//! that sends NaN is rolled back at once; an active one's commands are refused and counted).

use controller::wire::{CommandMessage, Estimate, Sensors};
use runtime::pipeline::ControllerEndpoint;
use runtime::role::RoleArgs;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    runtime::role::prepare_role_process();
    let (args, _) = RoleArgs::from_env()?;
    let mut endpoint = ControllerEndpoint::<Sensors, Estimate, CommandMessage>::open(&args)?;
    endpoint.ready();
    while let Some(input) = endpoint.next_tick()? {
        endpoint.publish(&input, CommandMessage { thrusts: [f64::NAN; 4], ..CommandMessage::default() })?;
    }
    endpoint.finish();
    Ok(())
}
