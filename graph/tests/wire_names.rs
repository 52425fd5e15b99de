//! The payload type names iceoryx2 compares when a process opens a channel are part of the
//! protocol: a controller or plant program of one's own built against an earlier Kestrel opens
//! the channels only if they are unchanged. Moving `runtime::channel::Wire` or a payload type to
//! another module changes them (it happened once, in a split of `channel.rs`: every outside
//! program built before failed with `IncompatibleTypes`). This pins them.

use graph::channels::{COMMAND, ESTIMATE, SENSORS, TRUTH};
use runtime::protocol::{CONTROL, CONTROL_ACK, SWAP_REPLY, SWAP_REQUEST};

#[test]
fn every_channel_keeps_its_payload_type_name() {
    let names = [
        (SENSORS.type_name(), "runtime::channel::Wire<controller::wire::Sensors>"),
        (ESTIMATE.type_name(), "runtime::channel::Wire<controller::wire::Estimate>"),
        (COMMAND.type_name(), "runtime::channel::Wire<controller::wire::CommandMessage>"),
        (TRUTH.type_name(), "runtime::channel::Wire<graph::channels::Truth>"),
        (CONTROL.type_name(), "runtime::channel::Wire<runtime::protocol::ControlRequest>"),
        (CONTROL_ACK.type_name(), "runtime::channel::Wire<runtime::protocol::ControlAck>"),
        (SWAP_REQUEST.type_name(), "runtime::channel::Wire<runtime::protocol::SwapRequest>"),
        (SWAP_REPLY.type_name(), "runtime::channel::Wire<runtime::protocol::SwapReply>"),
    ];
    for (name, pinned) in names {
        assert_eq!(name, pinned, "a payload type name changed: every program built before no longer opens the channel");
    }
}
