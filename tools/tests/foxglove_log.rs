//! The flight log as Foxglove and the Python `mcap` package read it (not Kestrel's own reader),
//! its protobuf messages decoded from the log's own schemas (`mcap-protobuf-support`):
//! the vehicle's pose and its reference as `foxglove.FrameTransform`s per sample, a
//! `foxglove.SceneUpdate` with the vehicle (its front marked) and the landing pad, the vehicle's
//! trail as a `foxglove.PosesInFrame` and the reference path as a line, the configuration in a
//! metadata record and as the attachment `config.toml`, in every topic a log time that never goes
//! backwards and chunks that never overlap in time — in a flight with a swap, whose two
//! generations answer the same ticks, too. And the layout of `docs/foxglove/kestrel-layout.json`
//! against a flight's log: every topic it shows is one the log declares, every plotted field one
//! its schema has.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use graph::flight_log::{REFERENCE_PATH_TOPIC, TRAIL_PERIOD, TRAIL_SPACING, TRAIL_TOPIC};
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FileDescriptorSet};
use serde_json::Value;

/// Reads a log with the `mcap` package, every message decoded by `mcap-protobuf-support` from the
/// FileDescriptorSet of its channel's schema: per topic its schema, count, whether its log time
/// ever went backwards in file order; the first truth's altitude (the message path
/// `/truth.state.z`); the scene's vehicle's arrows; the last trail's frame, poses and first
/// altitude, the last reference path's entity and points; the metadata records' names; whether
/// the configuration names the seed.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    summary = reader.get_summary()
    schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    chunks = [(c.message_start_time, c.message_end_time) for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)]
    overlapping = [[a, b] for a, b in zip(chunks, chunks[1:]) if b[0] < a[1]]
    last, counts, backwards = {}, {}, []
    encodings = sorted({(s.encoding, c.message_encoding) for c in summary.channels.values() for s in [summary.schemas[c.schema_id]]})
    for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
        topic = channel.topic
        if topic in last and message.log_time < last[topic] and topic not in backwards:
            backwards.append(topic)
        last[topic] = message.log_time
        counts[topic] = counts.get(topic, 0) + 1
        if topic == "/scene" and "scene_entities" not in locals():
            scene_entities = [e.id for e in decoded.entities]
            vehicle_arrows = [[a.shaft_length, a.pose.orientation.w] for a in decoded.entities[0].arrows]
        if topic == "/vehicle/trail":
            trail = {"frame": decoded.frame_id, "poses": len(decoded.poses), "first_z": decoded.poses[0].position.z}
        if topic == "/reference/path":
            path = {"frame": decoded.entities[0].frame_id, "entity": decoded.entities[0].id, "points": len(decoded.entities[0].lines[0].points)}
        if topic == "/truth" and "altitude" not in locals():
            altitude = decoded.state.z
        if topic == "/vehicle/pose" and "pose_z" not in locals():
            pose_z = decoded.translation.z
    metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    attachments = {a.name: a.data.decode() for a in reader.iter_attachments()}
print(json.dumps({
    "schemas": schema_of, "encodings": encodings, "counts": counts, "backwards": backwards, "metadata": sorted(metadata),
    "altitude": altitude, "pose_z": pose_z,
    "attachment": attachments.get("config.toml"), "scene_entities": scene_entities, "vehicle_arrows": vehicle_arrows,
    "trail": trail, "path": path,
    "chunks": len(chunks), "overlapping_chunks": overlapping,
    "config_names_the_seed": "seed = " in metadata.get("kestrel.flight", {}).get("config", ""),
}))
"#;

#[test]
fn foxglove_reads_a_pose_per_tick_the_configuration_and_time_that_never_goes_back() {
    let dir = common::temp_dir("foxglove-log");
    let report = common::fly(&["--mode", "lockstep", "--duration", "3", "--swap-at", "1500:smc"], &dir);
    let log = dir.join(&report.run_id).join("flight.mcap");
    let output = Command::new("python3").args(["-c", READER, log.to_str().expect("utf-8")]).output().expect("python3 runs");
    assert!(
        output.status.success(),
        "the Python mcap package reads the log (./test.sh installs them into a venv under target/: `pip install mcap mcap-protobuf-support protobuf`): {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let read: serde_json::Value = serde_json::from_slice(&output.stdout).expect("JSON");
    assert_eq!(read["encodings"], serde_json::json!([["protobuf", "protobuf"]]), "every channel protobuf: {read}");
    assert_eq!(read["schemas"]["/truth"], "kestrel.Truth", "{read}");
    let altitude = read["altitude"].as_f64().expect("/truth.state.z decodes");
    assert!(altitude > 1.0, "s1 hovers above 1 m: {read}");
    assert_eq!(read["pose_z"].as_f64(), Some(altitude), "the pose of the first truth is where it is: {read}");
    assert_eq!(read["schemas"]["/vehicle/pose"], "foxglove.FrameTransform", "{read}");
    // A pose and a reference at every tick the log holds whole: every `[record] sample_every`.
    let samples = 3000 / graph::config::RecordConfig::default().sample_every;
    assert_eq!(read["counts"]["/vehicle/pose"], samples, "one pose per sample: {read}");
    assert_eq!(read["schemas"]["/reference/pose"], "foxglove.FrameTransform", "{read}");
    assert_eq!(read["counts"]["/reference/pose"], samples, "the applied reference per sample: {read}");
    assert_eq!(read["schemas"]["/scene"], "foxglove.SceneUpdate", "{read}");
    assert_eq!(read["counts"]["/scene"], 3, "the scene at each chunk's start: {read}");
    assert_eq!(read["scene_entities"], serde_json::json!(["vehicle", "landing pad"]), "{read}");
    let arm_length = graph::Config::default().vehicle.arm_length;
    assert_eq!(read["vehicle_arrows"], serde_json::json!([[arm_length, 1.0]]), "one arrow along body +x, an arm long: {read}");
    // The trail and the reference path: a message every TRAIL_PERIOD, the last holding a pose every
    // TRAIL_SPACING up to it (3 s are too short to thin).
    let sent = (3.0 / TRAIL_PERIOD).ceil() as u64;
    let last_sent = (sent - 1) as f64 * TRAIL_PERIOD;
    let points = (last_sent / TRAIL_SPACING).round() as u64 + 1;
    assert_eq!(read["schemas"][TRAIL_TOPIC], "foxglove.PosesInFrame", "{read}");
    assert_eq!(read["counts"][TRAIL_TOPIC], sent, "{read}");
    assert_eq!(read["trail"], serde_json::json!({"frame": "world", "poses": points, "first_z": altitude}), "{read}");
    assert_eq!(read["schemas"][REFERENCE_PATH_TOPIC], "foxglove.SceneUpdate", "{read}");
    assert_eq!(read["counts"][REFERENCE_PATH_TOPIC], sent, "{read}");
    assert_eq!(read["path"], serde_json::json!({"frame": "world", "entity": "reference path", "points": points}), "{read}");
    assert_eq!(read["counts"]["/command/2"].as_u64().map(|n| n > 0), Some(true), "the shadow's commands on their own topic: {read}");
    assert_eq!(read["backwards"], serde_json::json!([]), "no topic's log time goes backwards: {read}");
    assert!(read["chunks"].as_u64().is_some_and(|n| n >= 3), "a chunk per simulated second at least: {read}");
    assert_eq!(read["overlapping_chunks"], serde_json::json!([]), "no chunk begins before the one before it ends: {read}");
    let metadata = read["metadata"].as_array().expect("metadata").iter().filter_map(|m| m.as_str()).collect::<Vec<_>>();
    assert!(metadata.contains(&"kestrel.flight") && metadata.contains(&"kestrel.controller.2"), "{read}");
    assert_eq!(read["config_names_the_seed"], true, "{read}");
    let config = std::fs::read_to_string(dir.join(&report.run_id).join("config.toml")).expect("config.toml");
    assert_eq!(read["attachment"], config.as_str(), "config.toml attached as it is");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The repository's Foxglove layout (README, "Look at a flight").
const LAYOUT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/foxglove/kestrel-layout.json");

/// The topic of the `foxglove.Log` events the Log panel shows (issue 28): the one topic the layout
/// may name before the flight log declares it; once declared, it must carry `foxglove.Log`.
const LOG_TOPIC: &str = "/log";

/// The panel ids of a layout's mosaic tree, leaf by leaf.
fn placed_panels(node: &Value, into: &mut Vec<String>) {
    match node {
        Value::String(id) => into.push(id.clone()),
        Value::Object(split) => {
            for side in ["first", "second"] {
                placed_panels(split.get(side).unwrap_or_else(|| panic!("a split without {side}: {node}")), into);
            }
        }
        other => panic!("a mosaic node is a panel id or a split: {other}"),
    }
}

/// The message `full_name` (`kestrel.Truth`, no leading dot) of a schema's descriptor set.
fn message<'a>(set: &'a FileDescriptorSet, full_name: &str) -> &'a DescriptorProto {
    set.file
        .iter()
        .flat_map(|file| file.message_type.iter().map(move |m| (format!("{}.{}", file.package(), m.name()), m)))
        .find(|(name, _)| name == full_name)
        .unwrap_or_else(|| panic!("the descriptor set holds no {full_name}"))
        .1
}

/// Walk `fields` (`state.z`) from message `root` of `set`: the last must be a single number or
/// bool, which a Plot panel draws; every one before it a single message.
fn plotted_field(set: &FileDescriptorSet, root: &str, fields: &str) -> Result<(), String> {
    let mut current = message(set, root);
    let names: Vec<&str> = fields.split('.').collect();
    for (i, name) in names.iter().enumerate() {
        let field = current.field.iter().find(|f| f.name() == *name).ok_or_else(|| format!("{} has no field {name}", current.name()))?;
        if field.label() == Label::Repeated {
            return Err(format!("{}.{name} is repeated", current.name()));
        }
        let last = i + 1 == names.len();
        match (field.r#type(), last) {
            (Type::Message, false) => current = message(set, field.type_name().trim_start_matches('.')),
            (Type::Message | Type::String | Type::Bytes | Type::Group, true) => {
                return Err(format!("{}.{name} is a {:?}, not a number", current.name(), field.r#type()))
            }
            (_, true) => return Ok(()),
            (kind, false) => return Err(format!("{}.{name} is a {kind:?}, with no fields", current.name())),
        }
    }
    Err("an empty path".into())
}

/// `docs/foxglove/kestrel-layout.json` against a real flight's log: its panels are the 3D panel,
/// the three plots, the parameters and the log, each placed in the mosaic once; the 3D panel
/// shows the scene in `world` and every topic it draws (the poses, the scene, the trail as a line,
/// the reference path) is one the log declares, with a schema the panel draws; every Plot path
/// is a declared topic and fields its channel's own schema (the FileDescriptorSet in the log, as
/// Foxglove reads it) has, ending at a number; the Log panel reads [`LOG_TOPIC`].
#[test]
fn the_layout_shows_only_topics_and_fields_the_flight_log_has() {
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(LAYOUT).expect("the layout file")).expect("the layout is JSON");
    for key in ["configById", "globalVariables", "userNodes", "layout"] {
        assert!(layout.get(key).is_some(), "Foxglove's layout format has {key}");
    }
    let config = layout["configById"].as_object().expect("configById");
    let mut placed = Vec::new();
    placed_panels(&layout["layout"], &mut placed);
    placed.sort();
    let mut configured: Vec<String> = config.keys().cloned().collect();
    configured.sort();
    assert_eq!(placed, configured, "every configured panel placed once, and only those");
    let kinds: BTreeMap<&str, usize> = placed.iter().fold(BTreeMap::new(), |mut kinds, id| {
        *kinds.entry(id.split_once('!').expect("a panel id is TYPE!ID").0).or_default() += 1;
        kinds
    });
    assert_eq!(kinds, BTreeMap::from([("3D", 1), ("Parameters", 1), ("Plot", 3), ("RosOut", 1)]), "the panels");

    let dir = common::temp_dir("foxglove-layout");
    let report = common::fly(&["--mode", "lockstep", "--duration", "1"], &dir);
    let bytes = std::fs::read(dir.join(&report.run_id).join("flight.mcap")).expect("the flight log");
    let _ = std::fs::remove_dir_all(&dir);
    let summary = mcap::Summary::read(&bytes).expect("a summary").expect("the log has one");
    let schemas: BTreeMap<String, (String, FileDescriptorSet)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().expect("a schema");
            (c.topic.clone(), (schema.name.clone(), FileDescriptorSet::decode(&schema.data[..]).expect("a FileDescriptorSet")))
        })
        .collect();

    let (id, three_d) = config.iter().find(|(id, _)| id.starts_with("3D!")).expect("the 3D panel");
    assert_eq!(three_d["followTf"], "world", "{id} displays the world frame");
    let drawn = three_d["topics"].as_object().expect("the 3D panel's topics");
    let drawable = ["foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.PosesInFrame"];
    for (topic, settings) in drawn {
        let (schema, _) = schemas.get(topic).unwrap_or_else(|| panic!("{id} draws {topic}, which the log does not declare"));
        assert!(drawable.contains(&schema.as_str()), "{id}: {topic} is a {schema}, which the 3D panel does not draw");
        assert_eq!(settings["visible"], true, "{id}: {topic} shown");
    }
    let in_log: BTreeSet<&String> = schemas.iter().filter(|(_, (schema, _))| drawable.contains(&schema.as_str())).map(|(t, _)| t).collect();
    assert_eq!(drawn.keys().collect::<BTreeSet<_>>(), in_log, "{id} draws every topic of the log it can");
    assert_eq!(drawn[TRAIL_TOPIC]["type"], "line", "the trail drawn as a line");

    let mut plotted = BTreeSet::new();
    for (id, plot) in config.iter().filter(|(id, _)| id.starts_with("Plot!")) {
        for path in plot["paths"].as_array().expect("a plot's paths") {
            let value = path["value"].as_str().expect("a message path");
            let (topic, fields) = value.split_once('.').unwrap_or_else(|| panic!("{id}: {value} names no field"));
            let (schema, set) = schemas.get(topic).unwrap_or_else(|| panic!("{id} plots {topic}, which the log does not declare"));
            if let Err(problem) = plotted_field(set, schema, fields) {
                panic!("{id} plots {value}: {problem} (the schema {schema} of {topic})");
            }
            assert_eq!(path["timestampMethod"], "receiveTime", "{id}: {value} against the log time, the simulated time");
            plotted.insert(value);
        }
    }
    for wanted in
        ["/truth.state.z", "/command.position_reference.z", "/sensors.applied_thrusts.T1", "/deadline_ledger.latency_ns.end_to_end"]
    {
        assert!(plotted.contains(wanted), "{wanted} plotted: {plotted:?}");
    }

    let (id, log) = config.iter().find(|(id, _)| id.starts_with("RosOut!")).expect("the log panel");
    assert_eq!(log["topicToRender"], LOG_TOPIC, "{id}");
    if let Some((schema, _)) = schemas.get(LOG_TOPIC) {
        assert_eq!(schema, "foxglove.Log", "{LOG_TOPIC} carries the Log panel's messages");
    }
}
