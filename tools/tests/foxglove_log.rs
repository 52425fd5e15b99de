//! The flight log as Foxglove and the Python `mcap` package read it (not Kestrel's own reader),
//! its protobuf messages decoded from the log's own schemas (`mcap-protobuf-support`):
//! the vehicle's pose and its reference as `foxglove.FrameTransform`s per sample, a
//! `foxglove.SceneUpdate` with the vehicle and the landing pad, the configuration in a metadata
//! record and as the attachment `config.toml`, in every topic a log time that never goes backwards
//! and chunks that never overlap in time — in a flight with a swap, whose two generations answer
//! the same ticks, too.

mod common;

use std::process::Command;

/// Reads a log with the `mcap` package, every message decoded by `mcap-protobuf-support` from the
/// FileDescriptorSet of its channel's schema: per topic its schema, count, whether its log time
/// ever went backwards in file order; the first truth's altitude (the message path
/// `/truth.state.z`); the metadata records' names; whether the configuration names the seed.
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
        if topic == "/truth" and "altitude" not in locals():
            altitude = decoded.state.z
        if topic == "/vehicle/pose" and "pose_z" not in locals():
            pose_z = decoded.translation.z
    metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    attachments = {a.name: a.data.decode() for a in reader.iter_attachments()}
print(json.dumps({
    "schemas": schema_of, "encodings": encodings, "counts": counts, "backwards": backwards, "metadata": sorted(metadata),
    "altitude": altitude, "pose_z": pose_z,
    "attachment": attachments.get("config.toml"), "scene_entities": scene_entities,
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
