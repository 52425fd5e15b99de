//! docs/protocol.md is what a program in another language follows: its tables are read here and
//! set against the Rust types, so that neither can change alone. Each channel's payload type
//! name; each payload's fields in order, with their offsets and sizes, and the payload's size;
//! each flag's value; each request and acknowledgement kind's code and name, all of them.
//!
//! The type names matter to programs in Rust too: iceoryx2 opens a channel only for a process
//! whose payload type name matches, so a program of one's own built against an earlier Kestrel
//! keeps opening the channels only while the names stay. Moving `runtime::channel::Wire` or a
//! payload type to another module renames it (a split of `channel.rs` once did: every outside
//! program built before failed with `IncompatibleTypes`).

use std::mem::{offset_of, size_of};

use controller::wire::{CommandMessage, Estimate, Sensors};
use graph::channels::{Truth, COMMAND, ESTIMATE, SENSORS, TRUTH};
use runtime::protocol::{AckKind, ControlAck, ControlRequest, RequestKind, CONTROL, CONTROL_ACK};
use runtime::wire::{Flag, Header};

const DOC: &str = include_str!("../../docs/protocol.md");

/// The rows of the first table after the heading that starts with `heading`, cells trimmed,
/// the header row and the rule left out.
fn table_after(heading: &str) -> Vec<Vec<String>> {
    let start = DOC.find(heading).unwrap_or_else(|| panic!("docs/protocol.md has no {heading:?}"));
    DOC[start..]
        .lines()
        .skip_while(|line| !line.starts_with('|'))
        .take_while(|line| line.starts_with('|'))
        .skip(2)
        .map(|line| line.trim_matches('|').split('|').map(|cell| cell.trim().to_string()).collect())
        .collect()
}

/// The bytes a field of the document's `type` takes.
fn size_of_type(text: &str) -> usize {
    match text {
        "u64" | "f64" => 8,
        array => {
            let n = array.strip_prefix("[f64; ").and_then(|rest| rest.strip_suffix(']')).and_then(|n| n.parse::<usize>().ok());
            8 * n.unwrap_or_else(|| panic!("docs/protocol.md: a type {array:?} the test does not know"))
        }
    }
}

/// The document's layout of `name` against the type's: `fields` are the Rust fields in order,
/// with their offsets; `size` the type's size.
fn check_layout(name: &str, size: usize, fields: &[(&str, usize)]) {
    let heading = format!("### {name} ({size} bytes)");
    let rows = table_after(&heading);
    let documented: Vec<(String, usize)> =
        rows.iter().map(|row| (row[0].clone(), row[1].parse().unwrap_or_else(|_| panic!("{name}: offset {:?}", row[1])))).collect();
    let actual: Vec<(String, usize)> = fields.iter().map(|(f, o)| (f.to_string(), *o)).collect();
    assert_eq!(documented, actual, "{name}: the fields and offsets of docs/protocol.md against the Rust type");
    // Each documented type fills the bytes up to the next field (or the end): no padding, no
    // overlap, and the size in the heading is the type's.
    for (i, row) in rows.iter().enumerate() {
        let end = rows.get(i + 1).map_or(size, |next| next[1].parse().expect("an offset"));
        assert_eq!(size_of_type(&row[2]), end - documented[i].1, "{name}.{}: its type {} against its room", row[0], row[2]);
    }
}

#[test]
fn every_payload_layout_is_the_documented_one() {
    check_layout(
        "Header",
        size_of::<Header>(),
        &[
            ("tick", offset_of!(Header, tick)),
            ("sim_time", offset_of!(Header, sim_time)),
            ("generation", offset_of!(Header, generation)),
            ("flags", offset_of!(Header, flags)),
            ("scheduled_ns", offset_of!(Header, scheduled_ns)),
            ("wake_ns", offset_of!(Header, wake_ns)),
            ("receive_ns", offset_of!(Header, receive_ns)),
            ("publish_ns", offset_of!(Header, publish_ns)),
            ("previous_receive_ns", offset_of!(Header, previous_receive_ns)),
        ],
    );
    check_layout(
        "Sensors",
        size_of::<Sensors>(),
        &[
            ("measured", offset_of!(Sensors, measured)),
            ("applied_thrusts", offset_of!(Sensors, applied_thrusts)),
            ("applied_filter_state", offset_of!(Sensors, applied_filter_state)),
        ],
    );
    check_layout("Estimate", size_of::<Estimate>(), &[("disturbance", offset_of!(Estimate, disturbance))]);
    check_layout(
        "CommandMessage",
        size_of::<CommandMessage>(),
        &[
            ("thrusts", offset_of!(CommandMessage, thrusts)),
            ("saturated", offset_of!(CommandMessage, saturated)),
            ("position_reference", offset_of!(CommandMessage, position_reference)),
            ("yaw_reference", offset_of!(CommandMessage, yaw_reference)),
            ("attitude_reference", offset_of!(CommandMessage, attitude_reference)),
            ("filter_state", offset_of!(CommandMessage, filter_state)),
        ],
    );
    check_layout(
        "Truth",
        size_of::<Truth>(),
        &[
            ("state", offset_of!(Truth, state)),
            ("disturbance", offset_of!(Truth, disturbance)),
            ("ground_effect", offset_of!(Truth, ground_effect)),
            ("on_ground", offset_of!(Truth, on_ground)),
        ],
    );
    check_layout(
        "ControlRequest",
        size_of::<ControlRequest>(),
        &[
            ("kind", offset_of!(ControlRequest, kind)),
            ("generation", offset_of!(ControlRequest, generation)),
            ("tick", offset_of!(ControlRequest, tick)),
            ("count", offset_of!(ControlRequest, count)),
        ],
    );
    check_layout(
        "ControlAck",
        size_of::<ControlAck>(),
        &[
            ("kind", offset_of!(ControlAck, kind)),
            ("generation", offset_of!(ControlAck, generation)),
            ("tick", offset_of!(ControlAck, tick)),
            ("value", offset_of!(ControlAck, value)),
            ("count", offset_of!(ControlAck, count)),
        ],
    );
}

#[test]
fn every_flag_and_kind_is_documented_with_its_code() {
    let flags: Vec<(String, u64)> =
        table_after("Flags, bits of").iter().map(|row| (row[0].clone(), row[1].parse().expect("a flag value"))).collect();
    let actual: Vec<(String, u64)> =
        [Flag::Stop, Flag::MissedPrevious, Flag::PlatformMissPrevious, Flag::Warmup, Flag::SafeCommandPrevious]
            .iter()
            .map(|f| (format!("{f:?}"), *f as u64))
            .collect();
    assert_eq!(flags, actual, "the header's flags");
    let documented = |heading: &str| -> Vec<(u64, String)> {
        table_after(heading).iter().map(|row| (row[0].parse().expect("a code"), row[1].clone())).collect()
    };
    let requests: Vec<(u64, String)> = RequestKind::ALL.iter().map(|k| (k.code(), format!("{k:?}"))).collect();
    assert_eq!(documented("Request kinds, on"), requests, "every request kind, in code order");
    let acks: Vec<(u64, String)> = AckKind::ALL.iter().map(|k| (k.code(), format!("{k:?}"))).collect();
    assert_eq!(documented("Acknowledgement kinds, on"), acks, "every acknowledgement kind, in code order");
}

#[test]
fn every_parameter_index_is_the_documented_one() {
    let documented: Vec<(usize, String, String)> = table_after("#### The parameters' indices")
        .iter()
        .map(|row| (row[0].parse().expect("an index"), row[1].trim_matches('`').to_string(), row[2].trim_matches('`').to_string()))
        .collect();
    let actual: Vec<(usize, String, String)> =
        controller::TUNABLE.iter().enumerate().map(|(i, t)| (i, t.key.to_string(), t.config_key.to_string())).collect();
    assert_eq!(documented, actual, "every parameter that can be set in flight, in index order");
    assert!(controller::TUNABLE.len() <= runtime::pipeline::MAX_PARAMETERS);
}

#[test]
fn every_channel_keeps_its_documented_payload_type_name() {
    let documented: Vec<(String, String)> = table_after("| channel | payload | type name's")
        .iter()
        .map(|row| (row[0].trim_matches('`').to_string(), row[2].trim_matches('`').to_string()))
        .collect();
    let actual: Vec<(String, String)> = [
        (SENSORS.name(), SENSORS.type_name()),
        (ESTIMATE.name(), ESTIMATE.type_name()),
        (COMMAND.name(), COMMAND.type_name()),
        (TRUTH.name(), TRUTH.type_name()),
        (CONTROL.name(), CONTROL.type_name()),
        (CONTROL_ACK.name(), CONTROL_ACK.type_name()),
    ]
    .iter()
    .map(|(name, type_name)| {
        let payload = type_name.strip_prefix("runtime::channel::Wire<").and_then(|t| t.strip_suffix('>'));
        (name.to_string(), payload.unwrap_or_else(|| panic!("{name}: {type_name} is not runtime::channel::Wire<T>")).to_string())
    })
    .collect();
    assert_eq!(documented, actual, "a payload type name changed: every program built before no longer opens the channel");
}
