//! `kestrel fly --live --live-control`: a WebSocket client of the Foxglove protocol sees the
//! `time`, `parameters` and `services` capabilities, gets the simulated clock, reads a gain,
//! sets it and gets it acknowledged (a bad value is answered with the value unchanged), and calls
//! the `swap` service and gets its outcome, which the report's events hold at the same tick; calls
//! `fault` (a stall refused, a stop of the observer done) and `stop`, each answered with its
//! tick, which the report's events hold; it sees the ledger row of every missed tick of a flight
//! with forced misses, each row with the misses so far, and the held and safe-command ticks, equal
//! to the report's.
//! Without `--live-control` the server advertises neither parameters nor services. In its own
//! test binary: one realtime flight at a time.

use std::io::BufReader;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use graph::messages::DeadlineLedger;
use kestrel::flight::{EventKind, FlightReport};
use prost::Message as _;
use serde_json::{json, Value};
use tungstenite::Message;

mod common;

use common::{temp_dir, KESTREL};

type Socket = tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<std::net::TcpStream>>;

fn start(dir: &std::path::Path, control: bool) -> (Child, Socket) {
    // Long enough for the calls: the stop ends it at once after them.
    let mut args =
        vec!["fly", "--mode", "realtime", "--duration", if control { "20" } else { "2" }, "--priority", "none", "--live", "127.0.0.1:0"];
    if control {
        // Misses forced at 3 s (the observer stopped for 30 ms), for the client to count.
        args.extend(["--live-control", "--fault", "3s:stop:observer:30ms"]);
    }
    let mut flight = Command::new(KESTREL)
        .args(&args)
        .arg("--run-dir")
        .arg(dir)
        .stdout(Stdio::piped())
        .stderr(if std::env::var_os("DEBUG_LIVE").is_some() { Stdio::inherit() } else { Stdio::piped() })
        .spawn()
        .expect("kestrel fly starts");
    let mut stdout = BufReader::new(flight.stdout.take().expect("stdout"));
    let socket = common::connect_live(&mut stdout);
    // The rest of stdout is drained, so that the supervisor never blocks on a full pipe.
    std::thread::spawn(move || std::io::copy(&mut stdout, &mut std::io::sink()));
    (flight, socket)
}

/// A second client, joining after the swap: at its subscription it is sent the scene and the
/// events so far (latched), before any new one. Returns the events it got first.
fn late_joiner_sees_the_scene_and_the_events(first: &Socket) -> Vec<graph::messages::Event> {
    let tungstenite::stream::MaybeTlsStream::Plain(tcp) = first.get_ref() else { panic!("a plain connection") };
    let mut socket = common::connect_live_at(&tcp.peer_addr().expect("the server's address").to_string());
    let (mut scene, mut events) = (None, None);
    while scene.is_none() || events.is_none() {
        let Message::Text(text) = socket.read().expect("a message") else { continue };
        let message: Value = serde_json::from_str(&text).expect("JSON");
        if message["op"] == "advertise" {
            for channel in message["channels"].as_array().expect("channels") {
                match channel["topic"].as_str() {
                    Some("/scene") => scene = Some(channel["id"].clone()),
                    Some("/events") => events = Some(channel["id"].clone()),
                    _ => {}
                }
            }
        }
    }
    let subscribe = json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": scene}, {"id": 2, "channelId": events}]});
    socket.send(Message::text(subscribe.to_string())).expect("subscribe");
    let (mut scenes, mut got) = (0, Vec::new());
    // The latched messages come first, at once: the scene, then the events so far in order.
    while scenes == 0 || got.is_empty() {
        let Message::Binary(data) = socket.read().expect("a message") else { continue };
        match (data[0], u32::from_le_bytes(data[1..5].try_into().unwrap())) {
            (1, 1) => scenes += 1,
            (1, 2) => got.push(graph::messages::Event::decode(&data[13..]).expect("a kestrel.Event")),
            _ => {}
        }
    }
    // The rest of what was latched, sent at once: half a second of this client's stream (the
    // scene goes on at 50 Hz), while the first client is not read — longer, and the server would
    // drop that client for its full queue.
    if let tungstenite::stream::MaybeTlsStream::Plain(tcp) = socket.get_ref() {
        tcp.set_read_timeout(Some(Duration::from_millis(300))).expect("a timeout");
    }
    let until = Instant::now() + Duration::from_millis(500);
    while let Some(Ok(message)) = (Instant::now() < until).then(|| socket.read()) {
        if let Message::Binary(data) = message {
            if data[0] == 1 && u32::from_le_bytes(data[1..5].try_into().unwrap()) == 2 {
                got.push(graph::messages::Event::decode(&data[13..]).expect("a kestrel.Event"));
            }
        }
    }
    let _ = socket.close(None);
    got
}

/// The next JSON message of `op`, other messages (and binary frames, given to `binary`) passed.
fn next_op(socket: &mut Socket, op: &str, mut binary: impl FnMut(&[u8])) -> Value {
    let deadline = Instant::now() + Duration::from_secs(20);
    while Instant::now() < deadline {
        match socket.read().expect("a message from the server") {
            Message::Text(text) => {
                let message: Value = serde_json::from_str(&text).expect("JSON");
                if message["op"] == op {
                    return message;
                }
            }
            Message::Binary(data) => binary(&data),
            _ => {}
        }
    }
    panic!("no {op} within 20 s");
}

/// Call service `service` (call `id`, a JSON `payload`): its answer, or the server's failure
/// message. Binary frames meanwhile go to `binary`.
fn call(socket: &mut Socket, service: u32, id: u32, payload: &[u8], mut binary: impl FnMut(&[u8])) -> Result<Value, String> {
    // A call: opcode 2, service id, call id, the encoding, the payload.
    let mut call = vec![2u8];
    call.extend(service.to_le_bytes());
    call.extend(id.to_le_bytes());
    call.extend(4u32.to_le_bytes());
    call.extend(b"json");
    call.extend(payload);
    socket.send(Message::binary(call)).expect("call");
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        assert!(Instant::now() < deadline, "no answer to call {id}");
        match socket.read().unwrap_or_else(|e| panic!("a message, before the answer to call {id}: {e}")) {
            // The answer: opcode 3, service id, call id, the encoding, the payload.
            Message::Binary(data) if data[0] == 3 => {
                assert_eq!(u32::from_le_bytes(data[5..9].try_into().unwrap()), id, "the call's id");
                let encoding = u32::from_le_bytes(data[9..13].try_into().unwrap()) as usize;
                return Ok(serde_json::from_slice(&data[13 + encoding..]).expect("a JSON answer"));
            }
            Message::Binary(data) => binary(&data),
            Message::Text(text) => {
                let message: Value = serde_json::from_str(&text).expect("JSON");
                if message["op"] == "serviceCallFailure" && message["callId"] == id {
                    return Err(message["message"].as_str().unwrap_or_default().to_string());
                }
            }
            _ => {}
        }
    }
}

/// The flight's end: its report, its exit status as `expected`.
fn finish(mut flight: Child, dir: &std::path::Path, expected: i32) -> FlightReport {
    let status = flight.wait().expect("the flight ends");
    let mut stderr = String::new();
    if let Some(mut piped) = flight.stderr.take() {
        std::io::Read::read_to_string(&mut piped, &mut stderr).expect("stderr");
    }
    assert_eq!(status.code(), Some(expected), "the flight's exit status: {status}\n{stderr}");
    let run = std::fs::read_dir(dir).expect("the run root").flatten().find(|e| e.path().is_dir()).expect("a run directory").path();
    FlightReport::read(&run.join("report.json")).expect("the report reads")
}

fn a_client_sets_a_gain_and_swaps_the_controller_through_the_live_view() {
    let dir = temp_dir("live-control");
    let (flight, mut socket) = start(&dir, true);
    let info = next_op(&mut socket, "serverInfo", |_| {});
    let capabilities: Vec<&str> = info["capabilities"].as_array().expect("capabilities").iter().filter_map(Value::as_str).collect();
    for wanted in ["time", "parameters", "parametersSubscribe", "services"] {
        assert!(capabilities.contains(&wanted), "{wanted} in {capabilities:?}");
    }
    // The flight's wall-clock start, in the last minute.
    let started: u64 = info["metadata"]["started_unix_ns"].as_str().and_then(|t| t.parse().ok()).expect("started_unix_ns");
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64;
    assert!(started <= now && now - started < 60_000_000_000, "{info}");
    // The services and the channels, in whichever order they come.
    let (mut services, mut ledger, mut log) = (None, None, None);
    while services.is_none() || ledger.is_none() || log.is_none() {
        let Message::Text(text) = socket.read().expect("a message from the server") else { continue };
        let message: Value = serde_json::from_str(&text).expect("JSON");
        let listed = |key: &str, field: &str, wanted: &str| {
            message[key].as_array().and_then(|items| items.iter().find(|i| i[field] == wanted)).map(|i| i["id"].clone())
        };
        match message["op"].as_str() {
            Some("advertiseServices") => {
                let id = |name: &str| listed("services", "name", name).and_then(|id| id.as_u64()).map(|id| id as u32);
                services = Some([id("swap"), id("fault"), id("stop")]);
            }
            Some("advertise") => {
                ledger = ledger.or(listed("channels", "topic", "/deadline_ledger"));
                log = log.or(listed("channels", "topic", "/log"));
            }
            _ => {}
        }
    }
    let [swap_id, fault_id, stop_id] = services.expect("services").map(|id| id.expect("the swap, fault and stop services"));
    let (ledger, log) = (ledger.expect("the ledger's channel"), log.expect("/log"));
    let subscribe = json!({"op": "subscribe", "subscriptions": [{"id": 9, "channelId": ledger}, {"id": 10, "channelId": log}]});
    socket.send(Message::text(subscribe.to_string())).expect("subscribe");

    // The simulated clock: time frames (opcode 2, u64 ns) that never go back; and the ledger's
    // rows (message data: opcode 1, subscription 9, log time, the row).
    // (The latest simulated time is also read while the closure lives: the calls wait for it.)
    let latest = std::cell::Cell::new(0u64);
    let mut times: Vec<u64> = Vec::new();
    let mut rows: Vec<DeadlineLedger> = Vec::new();
    let mut lines: Vec<String> = Vec::new();
    let mut time_of = |data: &[u8]| match (data[0], data.get(1..5).map(|b| u32::from_le_bytes(b.try_into().unwrap()))) {
        (2, _) => {
            times.push(u64::from_le_bytes(data[1..9].try_into().unwrap()));
            latest.set(*times.last().unwrap());
        }
        (1, Some(9)) => rows.push(DeadlineLedger::decode(&data[13..]).expect("a kestrel.DeadlineLedger")),
        (1, Some(10)) => lines.push(foxglove::messages::Log::decode(&data[13..]).expect("a foxglove.Log").message),
        _ => {}
    };
    let get = json!({"op": "getParameters", "parameterNames": ["controller.pd.kp_z"], "id": "get"});
    socket.send(Message::text(get.to_string())).expect("get");
    let values = next_op(&mut socket, "parameterValues", &mut time_of);
    assert_eq!(values["id"], "get");
    assert_eq!(values["parameters"][0]["name"], "controller.pd.kp_z");
    assert_eq!(values["parameters"][0]["value"].as_f64(), Some(150.0), "the configuration's kp_z (k1 k2 of DSMNDOBC's defaults)");

    let set = json!({"op": "setParameters", "parameters": [{"name": "controller.pd.kp_z", "value": 30.5}], "id": "set"});
    socket.send(Message::text(set.to_string())).expect("set");
    let applied = loop {
        let values = next_op(&mut socket, "parameterValues", &mut time_of);
        if values["id"] == "set" {
            break values;
        }
    };
    assert_eq!(applied["parameters"][0]["value"].as_f64(), Some(30.5), "{applied}");
    let refused = json!({"op": "setParameters", "parameters": [{"name": "controller.pd.kp_z", "value": -1.0}], "id": "bad"});
    socket.send(Message::text(refused.to_string())).expect("set");
    let unchanged = loop {
        let values = next_op(&mut socket, "parameterValues", &mut time_of);
        if values["id"] == "bad" {
            break values;
        }
    };
    assert_eq!(unchanged["parameters"][0]["value"].as_f64(), Some(30.5), "refused, the value stands: {unchanged}");

    let outcome = call(&mut socket, swap_id, 7, br#"{"to":"dsmndobc"}"#, &mut time_of).expect("the swap call is answered");
    // Swapped or rolled back: under the normal scheduler a loaded machine may keep the shadow
    // from 200 consecutive on-time commands. Either way the answer is the plant's decision.
    assert!(outcome["outcome"].as_str().is_some_and(|o| o == "swapped" || o.starts_with("rolled back")), "{outcome}");
    let late = late_joiner_sees_the_scene_and_the_events(&socket);
    // After the planned stop at 3 s: a fault the supervisor cannot do from outside is refused,
    // naming why; one it can is done, at a tick; then the flight is stopped, which closes the
    // connection.
    while latest.get() < 3_500_000_000 {
        if let Message::Binary(data) = socket.read().expect("a message") {
            time_of(&data);
        }
    }
    let refused = call(&mut socket, fault_id, 8, br#"{"fault":"stall:observer:5ms"}"#, &mut time_of).expect_err("a stall is refused");
    assert!(refused.contains("stall") && refused.contains("kill or stop"), "{refused}");
    let injected = call(&mut socket, fault_id, 9, br#"{"fault":"stop:observer:20ms"}"#, &mut time_of).expect("the fault is done");
    assert_eq!(injected["outcome"], "fault injected", "{injected}");
    let stopping = call(&mut socket, stop_id, 10, b"{}", &mut time_of).expect("the stop is done");
    assert_eq!(stopping["outcome"], "stopping", "{stopping}");
    // To the end of the flight, which closes the connection.
    while let Ok(message) = socket.read() {
        if let Message::Binary(data) = message {
            time_of(&data);
        }
    }
    drop(socket);
    let report = finish(flight, &dir, 130);
    let requested = report.events.iter().find(|e| e.kind == EventKind::FaultRequested).expect("the fault is an event");
    assert_eq!(Some(requested.tick), injected["tick"].as_u64(), "{injected} {requested:?}");
    assert!(report.events.iter().any(|e| e.kind == EventKind::StopRequested && Some(e.tick) == stopping["tick"].as_u64()));
    assert_eq!(report.outcome, kestrel::flight::Outcome::Interrupted);

    // Every miss reached the client, and every row carries the counts so far.
    let monitor = report.monitor.as_ref().expect("the monitor reported");
    let last = rows.last().expect("ledger rows").tick;
    let missed_seen: Vec<u64> = rows.iter().filter(|r| r.missed).map(|r| r.tick).collect();
    let missed_by_then: Vec<u64> = monitor.miss_ticks.iter().copied().filter(|&t| t <= last).collect();
    assert!(missed_by_then.len() >= 10, "the stopped observer made misses: {:?}", monitor.miss_ticks);
    assert_eq!(missed_seen, missed_by_then, "every missed tick's row, none throttled away");
    let counts = rows.last().unwrap().live_counts.expect("the live rows carry the counts");
    assert_eq!(counts.misses, missed_by_then.len() as u64);
    assert_eq!(counts.platform_misses + counts.host_misses + counts.runtime_misses, counts.misses);
    // Each miss held the last command or applied the safe one, as the plant counted them.
    assert_eq!(counts.held_ticks + counts.safe_command_ticks, counts.misses);
    // 30 ms without estimates: [failover] misses = 3 held, then the safe command.
    assert!(counts.held_ticks >= 3 && counts.safe_command_ticks > 0, "{counts:?}");
    let plant = report.plant.as_ref().expect("the plant reported");
    if missed_by_then.len() == monitor.miss_ticks.len() {
        // (A miss after the client's last row, realtime's own, would be the plant's alone.)
        assert_eq!((counts.held_ticks, counts.safe_command_ticks), (plant.held_ticks, plant.safe_command_ticks), "{counts:?}");
    }
    for row in &rows {
        let so_far = monitor.miss_ticks.iter().filter(|&&t| t <= row.tick).count() as u64;
        assert_eq!(row.live_counts.map(|c| c.misses), Some(so_far), "the counts at tick {}", row.tick);
    }

    assert!(times.len() >= 10 && times.windows(2).all(|w| w[1] >= w[0]), "time frames: {times:?}");
    assert!(times.last().is_some_and(|t| *t < 15_000_000_000), "simulated time, ns, stopped long before 20 s: {times:?}");
    let sets: Vec<_> = report.events.iter().filter(|e| e.kind == EventKind::ParametersSet).collect();
    assert_eq!(sets.len(), 1, "the good set and only it: {:?}", report.events);
    assert!(sets[0].event.contains("controller.pd.kp_z = 30.5"), "{:?}", sets[0]);
    let decided = report
        .events
        .iter()
        .find(|e| matches!(e.kind, EventKind::Swap | EventKind::Rollback) && e.generation == 2)
        .expect("the swap's decision is in the events");
    assert_eq!(Some(decided.tick), outcome["tick"].as_u64(), "{outcome}");
    assert_eq!(outcome["outcome"], decided.event, "the answer is the event");
    assert_eq!(report.active_generation, if decided.kind == EventKind::Swap { 2 } else { 1 });
    assert!(late.iter().any(|e| e.tick == decided.tick && e.generation == 2), "the late client got the decision: {late:?}");
    // The events as Log lines, each of them.
    assert!(lines.iter().any(|l| l.ends_with("parameter set: controller.pd.kp_z = 30.5")), "{lines:?}");
    let decision = if decided.kind == EventKind::Swap { "swapped" } else { "rolled back" };
    assert!(
        lines.iter().any(|l| l.starts_with(&format!("tick {}: {decision}", decided.tick)) && l.ends_with("(generation 2)")),
        "{lines:?}"
    );
    assert!(lines.iter().any(|l| l.contains("fault: ")), "the planned stop: {lines:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// One flight at a time: two realtime flights under the normal scheduler would make each
/// other's misses.
#[test]
fn the_live_view_acts_only_when_asked_to() {
    without_live_control_the_live_view_only_shows();
    a_client_sets_a_gain_and_swaps_the_controller_through_the_live_view();
}

fn without_live_control_the_live_view_only_shows() {
    let dir = temp_dir("live-no-control");
    let (flight, mut socket) = start(&dir, false);
    let info = next_op(&mut socket, "serverInfo", |_| {});
    let capabilities: Vec<&str> = info["capabilities"].as_array().expect("capabilities").iter().filter_map(Value::as_str).collect();
    assert!(capabilities.contains(&"time"), "{capabilities:?}");
    assert!(!capabilities.iter().any(|c| c.starts_with("parameters") || *c == "services"), "{capabilities:?}");
    let _ = socket.close(None);
    drop(socket);
    finish(flight, &dir, 0);
    let _ = std::fs::remove_dir_all(&dir);
}
