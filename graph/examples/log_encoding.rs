//! The flight log's encoding measured: JSON (what the monitor writes) against protobuf, for the
//! messages of a real flight log, as the monitor writes them (each message encoded, then
//! written into zstd chunks of one simulated second by the `mcap` writer) and as `kestrel
//! replay` and `kestrel report` read them (each message decoded). Reports the CPU time per tick
//! of each side (this thread's CPU clock, the median of `--rounds` rounds), the log's size, and
//! the ratios (docs/benchmarks/).
//!
//! The protobuf side is a schema with a named field per value (each value costs its tag byte, as
//! a field of a `.proto` does), written with `prost`; it carries the same numbers, the header's
//! nine fields included. The pose, reference and scene topics are left out of both sides.
//!
//! `cargo run --release -p kestrel-graph --example log_encoding -- RUN/flight.mcap [--rounds N]`

use std::collections::BTreeMap;
use std::io::Cursor;

use graph::flight_log::{self, CommandJson, EstimateJson, HeaderJson, LedgerJson, SensorsJson, TruthJson};
use prost::Message;

#[derive(Clone, PartialEq, prost::Message)]
struct HeaderPb {
    #[prost(uint64, tag = "1")]
    tick: u64,
    #[prost(double, tag = "2")]
    sim_time: f64,
    #[prost(uint64, tag = "3")]
    generation: u64,
    #[prost(uint64, tag = "4")]
    flags: u64,
    #[prost(fixed64, tag = "5")]
    scheduled_ns: u64,
    #[prost(fixed64, tag = "6")]
    wake_ns: u64,
    #[prost(fixed64, tag = "7")]
    receive_ns: u64,
    #[prost(fixed64, tag = "8")]
    publish_ns: u64,
    #[prost(fixed64, tag = "9")]
    previous_receive_ns: u64,
}

/// A topic's message: its header, its numbers (one named field each: not packed), its flags.
#[derive(Clone, PartialEq, prost::Message)]
struct SamplePb {
    #[prost(message, optional, tag = "1")]
    header: Option<HeaderPb>,
    #[prost(double, repeated, packed = "false", tag = "2")]
    values: Vec<f64>,
    #[prost(uint64, repeated, packed = "false", tag = "3")]
    integers: Vec<u64>,
}

fn header(h: &HeaderJson) -> Option<HeaderPb> {
    Some(HeaderPb {
        tick: h.tick,
        sim_time: h.sim_time.0,
        generation: h.generation,
        flags: h.flags,
        scheduled_ns: h.scheduled_ns,
        wake_ns: h.wake_ns,
        receive_ns: h.receive_ns,
        publish_ns: h.publish_ns,
        previous_receive_ns: h.previous_receive_ns,
    })
}

/// A message of the JSON side: the type the monitor serialises.
enum Typed {
    Sensors(SensorsJson),
    Truth(TruthJson),
    Estimate(EstimateJson),
    Command(CommandJson),
    Ledger(LedgerJson),
}

impl Typed {
    fn to_json(&self) -> Vec<u8> {
        match self {
            Typed::Sensors(m) => serde_json::to_vec(m),
            Typed::Truth(m) => serde_json::to_vec(m),
            Typed::Estimate(m) => serde_json::to_vec(m),
            Typed::Command(m) => serde_json::to_vec(m),
            Typed::Ledger(m) => serde_json::to_vec(m),
        }
        .expect("JSON")
    }
}

/// One tick's messages, in the monitor's order, both ways.
struct Tick {
    json: Vec<(usize, u64, Typed)>,
    protobuf: Vec<(usize, u64, SamplePb)>,
}

fn thread_cpu_ns() -> u64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// Write every tick as the monitor does: encode each message, hand it to the `mcap` writer, end
/// the chunk after each second; returns the file's bytes.
/// Encoded messages: (topic, log time, bytes).
type Encoded = Vec<(usize, u64, Vec<u8>)>;

fn write_log(ticks: &[Tick], ticks_per_chunk: usize, encode: &mut dyn FnMut(&Tick, &mut Encoded)) -> Vec<u8> {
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
    let mut encoded = Vec::with_capacity(8);
    let mut sequence = 0;
    for (k, tick) in ticks.iter().enumerate() {
        encoded.clear();
        encode(tick, &mut encoded);
        for (topic, log_time, bytes) in &encoded {
            let header = mcap::records::MessageHeader { channel_id: channels[*topic], sequence, log_time: *log_time, publish_time: 0 };
            sequence += 1;
            writer.write_to_known_channel(&header, bytes).expect("a message");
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
    let by_tick = |tick: u64| tick as usize;
    let mut ticks: Vec<Tick> = (0..n).map(|_| Tick { json: Vec::new(), protobuf: Vec::new() }).collect();
    let time = |t: f64| (t * 1e9).round() as u64;
    for s in &log.sensors {
        let Some(tick) = ticks.get_mut(by_tick(s.header.tick)) else { continue };
        let mut values = s.measured.to_array().to_vec();
        values.extend(s.applied_thrusts.to_array());
        let f = s.applied_filter_state;
        values.extend([f.roll.0, f.roll_rate.0, f.pitch.0, f.pitch_rate.0]);
        tick.json.push((0, time(s.header.sim_time.0), Typed::Sensors(*s)));
        tick.protobuf.push((0, time(s.header.sim_time.0), SamplePb { header: header(&s.header), values, integers: vec![] }));
    }
    for t in &log.truth {
        let Some(tick) = ticks.get_mut(by_tick(t.header.tick)) else { continue };
        let mut values = t.state.to_array().to_vec();
        values.extend(t.disturbance_array());
        values.push(t.ground_effect.0);
        tick.json.push((1, time(t.header.sim_time.0), Typed::Truth(*t)));
        tick.protobuf.push((
            1,
            time(t.header.sim_time.0),
            SamplePb { header: header(&t.header), values, integers: vec![u64::from(t.on_ground)] },
        ));
    }
    for e in &log.estimate {
        let Some(tick) = ticks.get_mut(by_tick(e.header.tick)) else { continue };
        tick.json.push((2, time(e.header.sim_time.0), Typed::Estimate(*e)));
        tick.protobuf.push((
            2,
            time(e.header.sim_time.0),
            SamplePb { header: header(&e.header), values: e.to_array().to_vec(), integers: vec![] },
        ));
    }
    for c in &log.command {
        let Some(tick) = ticks.get_mut(by_tick(c.header.tick)) else { continue };
        let mut values = c.thrusts.to_array().to_vec();
        let (p, a, f) = (c.position_reference, c.attitude_reference, c.filter_state);
        values.extend([p.x.0, p.y.0, p.z.0, c.yaw_reference.0, a.phi.0, a.theta.0, f.roll.0, f.roll_rate.0, f.pitch.0, f.pitch_rate.0]);
        tick.json.push((3, time(c.header.sim_time.0), Typed::Command(*c)));
        tick.protobuf.push((
            3,
            time(c.header.sim_time.0),
            SamplePb { header: header(&c.header), values, integers: vec![u64::from(c.saturated)] },
        ));
    }
    for l in &log.ledger {
        let Some(tick) = ticks.get_mut(by_tick(l.tick)) else { continue };
        let mut integers = vec![l.tick, u64::from(l.missed), u64::from(l.platform_miss), l.applied_generation.unwrap_or(0)];
        integers.extend([u64::from(l.tracked), u64::from(l.saturated)]);
        integers.extend(l.latency_ns.0);
        tick.json.push((4, time(l.sim_time.0), Typed::Ledger(*l)));
        tick.protobuf.push((4, time(l.sim_time.0), SamplePb { header: None, values: vec![l.sim_time.0], integers }));
    }
    let ticks_per_chunk = 1000;
    let (mut json_write, mut protobuf_write, mut json_read, mut protobuf_read) = (vec![], vec![], vec![], vec![]);
    let (mut json_bytes, mut protobuf_bytes) = (0, 0);
    let messages: usize = ticks.iter().map(|t| t.json.len()).sum();
    let json_encoded: Vec<(usize, Vec<u8>)> = ticks.iter().flat_map(|t| t.json.iter().map(|(topic, _, m)| (*topic, m.to_json()))).collect();
    let protobuf_encoded: Vec<Vec<u8>> = ticks.iter().flat_map(|t| t.protobuf.iter().map(|(_, _, m)| m.encode_to_vec())).collect();
    // This thread's CPU time of `work`, per tick, and what it gave.
    let per_tick = |work: &mut dyn FnMut() -> usize| {
        let start = thread_cpu_ns();
        let given = work();
        ((thread_cpu_ns() - start) as f64 / n as f64, given)
    };
    for _ in 0..rounds {
        // Writing: the JSON side encodes the typed message (serde_json, as the monitor does).
        let (cpu, bytes) = per_tick(&mut || {
            write_log(&ticks, ticks_per_chunk, &mut |tick, out| {
                out.extend(tick.json.iter().map(|(topic, time, m)| (*topic, *time, m.to_json())))
            })
            .len()
        });
        json_write.push(cpu);
        json_bytes = bytes;
        let (cpu, bytes) = per_tick(&mut || {
            write_log(&ticks, ticks_per_chunk, &mut |tick, out| {
                out.extend(tick.protobuf.iter().map(|(topic, time, m)| (*topic, *time, m.encode_to_vec())))
            })
            .len()
        });
        protobuf_write.push(cpu);
        protobuf_bytes = bytes;
        // Reading: every message decoded into its type.
        let (cpu, json_count) = per_tick(&mut || json_encoded.iter().map(|(topic, bytes)| decode_json(*topic, bytes)).sum());
        json_read.push(cpu);
        let (cpu, protobuf_count) = per_tick(&mut || {
            protobuf_encoded
                .iter()
                .map(|bytes| SamplePb::decode(bytes.as_slice()).map_or(0, |m| usize::from(m.header.is_some() || !m.integers.is_empty())))
                .sum()
        });
        protobuf_read.push(cpu);
        assert_eq!(json_count + protobuf_count, 2 * messages, "every message decoded");
    }
    let (jw, pw, jr, pr) = (median(json_write), median(protobuf_write), median(json_read), median(protobuf_read));
    println!("log: {path}: {n} ticks, {messages} messages (sensors, truth, estimate, command, ledger), {rounds} rounds, medians");
    println!(
        "write (encode + zstd chunks), CPU per tick: JSON {:.2} µs, protobuf {:.2} µs: JSON / protobuf {:.2}",
        jw / 1e3,
        pw / 1e3,
        jw / pw
    );
    println!(
        "read (decode), CPU per tick:                JSON {:.2} µs, protobuf {:.2} µs: JSON / protobuf {:.2}",
        jr / 1e3,
        pr / 1e3,
        jr / pr
    );
    println!(
        "size: JSON {:.1} MB ({:.0} B/tick), protobuf {:.1} MB ({:.0} B/tick): JSON / protobuf {:.2}",
        json_bytes as f64 / 1e6,
        json_bytes as f64 / n as f64,
        protobuf_bytes as f64 / 1e6,
        protobuf_bytes as f64 / n as f64,
        json_bytes as f64 / protobuf_bytes as f64
    );
}

fn decode_json(topic: usize, bytes: &[u8]) -> usize {
    let ok = match topic {
        0 => serde_json::from_slice::<SensorsJson>(bytes).is_ok(),
        1 => serde_json::from_slice::<TruthJson>(bytes).is_ok(),
        2 => serde_json::from_slice::<EstimateJson>(bytes).is_ok(),
        3 => serde_json::from_slice::<CommandJson>(bytes).is_ok(),
        _ => serde_json::from_slice::<LedgerJson>(bytes).is_ok(),
    };
    usize::from(ok)
}
