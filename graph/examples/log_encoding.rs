//! The flight log's encoding measured: the protobuf messages of `graph/proto/kestrel.proto`
//! (what the monitor writes since the switch from JSON), for the messages of a real flight log,
//! as the monitor writes them (each message encoded, then written into zstd chunks of one
//! simulated second by the `mcap` writer) and as `kestrel replay` and `kestrel report` read them
//! (each message decoded). Reports the CPU time per tick of each (this thread's CPU clock, the
//! median of `--rounds` rounds) and the log's size (docs/benchmarks/2026-12-21-log-encoding.md).
//!
//! The JSON side this example measured before the switch is retired with the JSON types it
//! encoded: its figures, and those of the protobuf prototype set against it, stay in the dated
//! benchmark page (measured with this example at the commit that wrote them). The pose,
//! reference and scene topics are left out, as they were then.
//!
//! `cargo run --release -p kestrel-graph --example log_encoding -- RUN/flight.mcap [--rounds N]`

use std::collections::BTreeMap;
use std::io::Cursor;

use graph::flight_log;
use graph::messages as pb;
use prost::Message;

/// A message as the monitor writes it.
enum Typed {
    Sensors(pb::Sensors),
    Truth(pb::Truth),
    Estimate(pb::Estimate),
    Command(pb::Command),
    Ledger(pb::DeadlineLedger),
}

impl Typed {
    fn encode(&self, buffer: &mut Vec<u8>) {
        match self {
            Typed::Sensors(m) => m.encode(buffer),
            Typed::Truth(m) => m.encode(buffer),
            Typed::Estimate(m) => m.encode(buffer),
            Typed::Command(m) => m.encode(buffer),
            Typed::Ledger(m) => m.encode(buffer),
        }
        .expect("a Vec grows to hold any message")
    }
}

/// One tick's messages, in the monitor's order: (topic, log time, message).
type Tick = Vec<(usize, u64, Typed)>;

fn thread_cpu_ns() -> u64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// Write every tick as the monitor does: encode each message into one reused buffer, hand it to
/// the `mcap` writer, end the chunk after each second; returns the file's bytes.
fn write_log(ticks: &[Tick], ticks_per_chunk: usize) -> Vec<u8> {
    let options = mcap::WriteOptions::new()
        .profile("")
        .compression_threads(0)
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .chunk_size(None);
    let mut writer = options.create(Cursor::new(Vec::new())).expect("a writer");
    let channels: Vec<u16> = (0..5)
        .map(|i| {
            let schema = writer.add_schema(&format!("s{i}"), "x", b"").expect("schema");
            writer.add_channel(schema, &format!("/t{i}"), "x", &BTreeMap::new()).expect("channel")
        })
        .collect();
    let mut buffer = Vec::with_capacity(4096);
    let mut sequence = 0;
    for (k, tick) in ticks.iter().enumerate() {
        for (topic, log_time, message) in tick {
            buffer.clear();
            message.encode(&mut buffer);
            let header = mcap::records::MessageHeader { channel_id: channels[*topic], sequence, log_time: *log_time, publish_time: 0 };
            sequence += 1;
            writer.write_to_known_channel(&header, &buffer).expect("a message");
        }
        if (k + 1) % ticks_per_chunk == 0 {
            writer.flush().expect("a chunk");
        }
    }
    writer.finish().expect("the summary");
    writer.into_inner().into_inner()
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args.first().expect("usage: log_encoding RUN/flight.mcap [--rounds N]");
    let rounds: usize = args.iter().position(|a| a == "--rounds").and_then(|i| args.get(i + 1)).map_or(5, |n| n.parse().expect("N"));
    let log = flight_log::read(std::path::Path::new(path)).expect("a flight log");
    let n = log.ledger.len();
    let mut ticks: Vec<Tick> = (0..n).map(|_| Vec::new()).collect();
    let time = |t: f64| (t * 1e9).round() as u64;
    let mut put = |tick: u64, topic: usize, sim_time: f64, message: Typed| {
        if let Some(messages) = ticks.get_mut(tick as usize) {
            messages.push((topic, time(sim_time), message));
        }
    };
    for s in &log.sensors {
        put(s.header.tick, 0, s.header.sim_time, Typed::Sensors(*s));
    }
    for t in &log.truth {
        put(t.header.tick, 1, t.header.sim_time, Typed::Truth(*t));
    }
    for e in &log.estimate {
        put(e.header.tick, 2, e.header.sim_time, Typed::Estimate(*e));
    }
    for c in &log.command {
        put(c.header.tick, 3, c.header.sim_time, Typed::Command(*c));
    }
    for l in &log.ledger {
        put(l.tick, 4, l.sim_time, Typed::Ledger(*l));
    }
    let ticks_per_chunk = 1000;
    let (mut write, mut read) = (vec![], vec![]);
    let mut bytes = 0;
    let messages: usize = ticks.iter().map(Vec::len).sum();
    let encoded: Vec<(usize, Vec<u8>)> = ticks
        .iter()
        .flatten()
        .map(|(topic, _, m)| {
            let mut buffer = Vec::new();
            m.encode(&mut buffer);
            (*topic, buffer)
        })
        .collect();
    // This thread's CPU time of `work`, per tick, and what it gave.
    let per_tick = |work: &mut dyn FnMut() -> usize| {
        let start = thread_cpu_ns();
        let given = work();
        ((thread_cpu_ns() - start) as f64 / n as f64, given)
    };
    for _ in 0..rounds {
        let (cpu, written) = per_tick(&mut || write_log(&ticks, ticks_per_chunk).len());
        write.push(cpu);
        bytes = written;
        // Reading: every message decoded into its type, as `flight_log::read` does.
        let (cpu, count) = per_tick(&mut || encoded.iter().map(|(topic, bytes)| decode(*topic, bytes)).sum());
        read.push(cpu);
        assert_eq!(count, messages, "every message decoded");
    }
    let (w, r) = (median(write), median(read));
    println!("log: {path}: {n} ticks, {messages} messages (sensors, truth, estimate, command, ledger), {rounds} rounds, medians");
    println!("write (encode + zstd chunks), CPU per tick: protobuf {:.2} µs", w / 1e3);
    println!("read (decode), CPU per tick:                protobuf {:.2} µs", r / 1e3);
    println!("size: protobuf {:.1} MB ({:.0} B/tick)", bytes as f64 / 1e6, bytes as f64 / n as f64);
}

fn decode(topic: usize, bytes: &[u8]) -> usize {
    let ok = match topic {
        0 => pb::Sensors::decode(bytes).is_ok(),
        1 => pb::Truth::decode(bytes).is_ok(),
        2 => pb::Estimate::decode(bytes).is_ok(),
        3 => pb::Command::decode(bytes).is_ok(),
        _ => pb::DeadlineLedger::decode(bytes).is_ok(),
    };
    usize::from(ok)
}
