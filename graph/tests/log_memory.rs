//! The flight log's writer holds the same memory however long the flight: a counting global
//! allocator watches the heap the writer keeps (live bytes) over a thousand chunks of a monitor's
//! log, every channel written, from the moment the 3D panel's trail and reference path are as
//! long as they get (their messages grow until then, and never past it). (The `mcap` crate's writer, which Kestrel used before, kept each
//! chunk's index until the end: ~0.6 KB a chunk, 2 MB an hour of flight.) The log it writes is
//! read back both by Kestrel's reader and by the `mcap` crate's, summary included.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicI64, Ordering};

use controller::wire::{CommandMessage, Estimate, Sensors};
use graph::channels::Truth;
use graph::flight_log::{self, FinishedTick, FlightLog, Source, TickDigests};
use runtime::ledger::Stage;
use runtime::wire::Header;

struct LiveBytes;

// Only the test's thread counts: the harness's threads allocate now and then.
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static LIVE: AtomicI64 = AtomicI64::new(0);

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

unsafe impl GlobalAlloc for LiveBytes {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            LIVE.fetch_add(layout.size() as i64, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if counting() {
            LIVE.fetch_sub(layout.size() as i64, Ordering::Relaxed);
        }
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            LIVE.fetch_add(new_size as i64 - layout.size() as i64, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: LiveBytes = LiveBytes;

/// Ticks a chunk spans in this test (1 ms ticks, 10 ms chunks: a thousand chunks in 10,000 ticks).
const CHUNK_TICKS: u64 = 10;
/// Chunks measured.
const CHUNKS: u64 = 1_000;

/// Chunks before the measurement: the trail and the reference path hold their most points
/// (`TRAIL_POSES`, `TRAIL_SPACING` apart: their largest message) when the trail first thins, and
/// every buffer has its size a hundred chunks after.
fn warm_up_chunks() -> u64 {
    let full_ticks = (flight_log::TRAIL_POSES as f64 * flight_log::TRAIL_SPACING / 0.001).round() as u64;
    full_ticks.div_ceil(CHUNK_TICKS) + 100
}

fn log_tick(log: &mut FlightLog, tick: u64) {
    let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, publish_ns: 1_000 + tick, ..Header::default() };
    let whole = log.holds_whole(tick);
    if whole {
        log.sensors(&header, &Sensors { measured: [tick as f64 * 0.1; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
        log.truth(&header, &Truth { state: [tick as f64 / 3.0; 12], ..Truth::default() });
        log.estimate(&header, &Estimate { disturbance: [tick as f64 * 0.01; 4] });
        log.reference(header.sim_time, header.publish_ns, &[tick as f64 / 5.0, 0.5, 2.0], 0.0);
        log.command(&header, &CommandMessage { thrusts: [tick as f64; 4], ..CommandMessage::default() });
        // A shadow's commands on a channel of their own.
        let shadow = Header { generation: 2, ..header };
        log.command(&shadow, &CommandMessage { thrusts: [tick as f64 + 1.0; 4], ..CommandMessage::default() });
    }
    log.finished_tick(&FinishedTick {
        tick,
        sim_time: Some(header.sim_time),
        missed: false,
        safe_command: false,
        platform_miss: false,
        host_miss: false,
        applied_generation: Some(1),
        tracked: true,
        saturated: false,
        latency_ns: &[tick + 1; Stage::COUNT],
        digests: TickDigests { truth: Some(tick), signals: Some(!tick), estimated: true, answered: 1 },
    });
}

#[test]
fn the_log_writer_holds_the_same_memory_over_a_thousand_chunks_once_its_paths_are_full() {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("log-memory-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a directory for the log");
    let path = dir.join("flight.mcap");
    let mut log = FlightLog::with_chunk_seconds(&path, Source::Monitor, CHUNK_TICKS as f64 * 0.001).expect("a log");
    log.set_sample_every(10);
    log.set_vehicle(0.225);
    log.attachment("config.toml", "application/toml", b"seed = 7\n");
    // Made before counting starts: its own growth is not the writer's.
    let warm_up = warm_up_chunks();
    let chunks = warm_up + CHUNKS;
    let mut live_at = Vec::with_capacity(CHUNKS as usize);
    COUNTING.with(|c| c.set(true));
    for tick in 0..chunks * CHUNK_TICKS {
        log_tick(&mut log, tick);
        let chunk = (tick + 1) / CHUNK_TICKS;
        if (tick + 1).is_multiple_of(CHUNK_TICKS) && chunk >= warm_up && (chunk - warm_up).is_multiple_of(100) {
            live_at.push(LIVE.load(Ordering::Relaxed));
        }
    }
    COUNTING.with(|c| c.set(false));
    log.finish().expect("the log finishes");

    // Every buffer has reached its size by the warm-up's end; from there, not one byte more is held.
    let after_warm_up = live_at[0];
    let growth: Vec<i64> = live_at.iter().map(|live| live - after_warm_up).collect();
    assert_eq!(growth.len() as u64, CHUNKS / 100 + 1, "a reading every 100 chunks");
    assert!(
        growth.iter().all(|&g| g <= 0),
        "the writer's heap grew with the chunks: bytes held beyond those at chunk {warm_up}, every 100 chunks: {growth:?}"
    );

    // Kestrel's reader: every tick, the summary checked against the data.
    let record = flight_log::read(&path).expect("Kestrel's reader reads the log");
    assert_eq!(record.ledger.len() as u64, chunks * CHUNK_TICKS);
    assert_eq!(record.truth.len() as u64, chunks * CHUNK_TICKS / 10);
    // The `mcap` crate's reader: the summary's chunk indexes and statistics, and every message.
    let bytes = std::fs::read(&path).expect("the log");
    let summary = mcap::Summary::read(&bytes).expect("a summary").expect("the log has one");
    let stats = summary.stats.clone().expect("statistics");
    // A chunk a 10 ms of flight (the first closes at tick 19: the tick length is learnt from
    // tick 10's sample), and before them the one of schemas and channels the attachment closed.
    assert_eq!(summary.chunk_indexes.len() as u64, chunks, "the chunk indexes");
    assert_eq!(u64::from(stats.chunk_count), chunks, "the statistics' chunks");
    let mut streamed = 0;
    for index in &summary.chunk_indexes {
        streamed += summary
            .stream_chunk(&bytes, index)
            .expect("the chunk an index points at")
            .collect::<Result<Vec<_>, _>>()
            .expect("its messages")
            .len();
    }
    let messages = mcap::MessageStream::new(&bytes).expect("a stream").collect::<Result<Vec<_>, _>>().expect("every message").len();
    assert_eq!(
        (streamed, stats.message_count),
        (messages, messages as u64),
        "messages through the chunk indexes, counted, and in the file"
    );
    let ledger = summary.channels.values().find(|c| c.topic == "/deadline_ledger").expect("the ledger's channel");
    assert_eq!(stats.channel_message_counts[&ledger.id], chunks * CHUNK_TICKS);
    // The 3D panel's paths, every `TRAIL_PERIOD` of the flight.
    let trail = summary.channels.values().find(|c| c.topic == flight_log::TRAIL_TOPIC).expect("the trail's channel");
    let every = (flight_log::TRAIL_PERIOD / 0.001).round() as u64;
    assert_eq!(stats.channel_message_counts[&trail.id], (chunks * CHUNK_TICKS).div_ceil(every));
    let _ = std::fs::remove_dir_all(&dir);
}
