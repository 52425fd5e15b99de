//! `kestrel fly --live`: during a realtime flight, a WebSocket client of the Foxglove protocol
//! (`foxglove.sdk.v1`) gets the server's info and the flight log's channels, subscribes, and
//! decodes the pose and truth messages (protobuf, the SDK's `foxglove.FrameTransform` and
//! Kestrel's `kestrel.Truth`) as they come, throttled to 50 Hz of simulated time; the
//! flight completes as it would without it. A taken or malformed address is refused before
//! anything starts.

use std::io::BufReader;
use std::net::TcpListener;
use std::process::{Command, Stdio};

use foxglove::messages::FrameTransform;
use graph::messages::Truth;
use prost::Message as _;
use serde_json::{json, Value};
use tungstenite::Message;

mod common;

use common::{kestrel, temp_dir, KESTREL};

/// Simulated time between two live messages of a topic, ns (the live view's throttle).
const LIVE_PERIOD_NS: u64 = 20_000_000;

#[test]
fn a_client_gets_the_channels_and_decodes_pose_and_truth_during_a_flight() {
    let dir = temp_dir("live");
    let mut flight = Command::new(KESTREL)
        .args(["fly", "--mode", "realtime", "--duration", "6", "--live", "127.0.0.1:0", "--run-dir", dir.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("kestrel fly starts");
    let mut stdout = BufReader::new(flight.stdout.take().expect("stdout"));
    let mut socket = common::connect_live(&mut stdout);
    let mut server_info = None;
    let mut channels: Vec<Value> = Vec::new();
    let wanted = [
        "/sensors",
        "/truth",
        "/estimate",
        "/command",
        "/deadline_ledger",
        "/events",
        "/vehicle/pose",
        "/reference/pose",
        "/scene",
        "/vehicle/trail",
        "/reference/path",
        "/log",
    ];
    while server_info.is_none() || !wanted.iter().all(|t| channels.iter().any(|c| c["topic"] == *t)) {
        match socket.read().expect("a message from the server") {
            Message::Text(text) => {
                let message: Value = serde_json::from_str(&text).expect("JSON");
                match message["op"].as_str() {
                    Some("serverInfo") => server_info = Some(message),
                    Some("advertise") => channels.extend(message["channels"].as_array().expect("channels").iter().cloned()),
                    _ => {}
                }
            }
            Message::Ping(_) | Message::Pong(_) => {}
            other => panic!("before subscribing, a {other:?}"),
        }
    }
    let info = server_info.expect("serverInfo");
    assert!(info["name"].as_str().is_some_and(|n| n.starts_with("kestrel ")), "{info}");
    let channel = |topic: &str| channels.iter().find(|c| c["topic"] == topic).expect("advertised").clone();
    let (pose, truth) = (channel("/vehicle/pose"), channel("/truth"));
    assert_eq!(pose["schemaName"], "foxglove.FrameTransform");
    for channel in [&pose, &truth] {
        assert_eq!(channel["encoding"], "protobuf", "{channel}");
        assert_eq!(channel["schemaEncoding"], "protobuf", "{channel}");
    }
    assert_eq!(truth["schemaName"], "kestrel.Truth");
    let subscribe = json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": pose["id"]}, {"id": 2, "channelId": truth["id"]}]});
    socket.send(Message::text(subscribe.to_string())).expect("subscribe");
    let mut times: [Vec<u64>; 2] = [Vec::new(), Vec::new()];
    while times.iter().any(|t| t.len() < 25) {
        let Message::Binary(data) = socket.read().expect("a message from the server") else { continue };
        if data[0] == 2 {
            // The server's time (the simulated clock): tools/tests/live_control.rs reads it.
            continue;
        }
        // Message data: opcode 1, subscription id (u32 LE), log time (u64 LE), the payload.
        assert_eq!(data[0], 1, "a message data frame");
        let subscription = u32::from_le_bytes(data[1..5].try_into().unwrap());
        let log_time = u64::from_le_bytes(data[5..13].try_into().unwrap());
        let payload = &data[13..];
        match subscription {
            1 => {
                let pose = FrameTransform::decode(payload).expect("a foxglove.FrameTransform");
                assert_eq!(pose.parent_frame_id, "world");
                assert_eq!(pose.child_frame_id, "body");
                assert!(pose.translation.is_some_and(|t| t.z > 1.0), "{pose:?}");
            }
            2 => {
                let truth = Truth::decode(payload).expect("a kestrel.Truth");
                assert_eq!(truth.header.sim_time, truth.header.tick as f64 * 0.001, "{truth:?}");
            }
            other => panic!("a message of subscription {other}"),
        }
        times[subscription as usize - 1].push(log_time);
    }
    for series in &times {
        for pair in series.windows(2) {
            assert!(pair[1] >= pair[0] + LIVE_PERIOD_NS, "throttled to 50 Hz of simulated time: {pair:?}");
        }
    }
    let _ = socket.close(None);
    drop(socket);
    let status = flight.wait().expect("the flight ends");
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut flight.stderr.take().expect("stderr"), &mut stderr).expect("stderr");
    assert!(status.success(), "the flight completes with a live view: {status}\n{stderr}");
    assert!(!stderr.contains("without it"), "the live view started: {stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_taken_or_malformed_live_address_is_refused_before_anything_starts() {
    let taken = TcpListener::bind("127.0.0.1:0").expect("a port");
    let address = taken.local_addr().expect("its address").to_string();
    let dir = temp_dir("live-refused");
    for (value, expected) in [(address.as_str(), "cannot listen there"), ("localhost", "is not an address: expected IP:PORT")] {
        let output = kestrel(&["fly", "--mode", "lockstep", "--duration", "1", "--live", value, "--run-dir", dir.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(2), "bad input: {stderr}");
        assert!(stderr.contains(&format!("--live {}", if value == "localhost" { "\"localhost\"" } else { value })), "{stderr}");
        assert!(stderr.contains(expected), "{stderr}");
        assert_eq!(std::fs::read_dir(&dir).expect("dir").count(), 0, "nothing started: no run directory");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_lockstep_flight_watched_live_goes_at_the_pace_of_its_clock_and_flies_the_same() {
    let dir = temp_dir("live-lockstep");
    let fly = |live: bool| {
        let mut args = vec!["fly", "--mode", "lockstep", "--duration", "1.5", "--seed", "4", "--run-dir", dir.to_str().unwrap()];
        if live {
            args.extend(["--live", "127.0.0.1:0"]);
        }
        let started = std::time::Instant::now();
        let output = kestrel(&args);
        let text = String::from_utf8_lossy(&output.stdout).to_string();
        assert!(output.status.success(), "{text}{}", String::from_utf8_lossy(&output.stderr));
        let digest = text.lines().find(|l| l.starts_with("truth digest:")).expect("a truth digest line").to_string();
        (started.elapsed(), digest)
    };
    let (watched, watched_digest) = fly(true);
    let (alone, alone_digest) = fly(false);
    // Paced: 1,500 ticks of 1 ms take at least 1.5 s of wall clock; unwatched, as fast as they go.
    assert!(watched.as_secs_f64() >= 1.5, "the watched flight took {watched:?}");
    println!("lockstep 1.5 s: watched live {watched:?}, alone {alone:?}");
    assert_eq!(watched_digest, alone_digest, "pacing changes when a tick starts, never what it computes");
    let _ = std::fs::remove_dir_all(&dir);
}
