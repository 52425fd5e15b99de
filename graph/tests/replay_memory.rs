//! A replay streams its log: what it holds while it goes through the ticks (the reader's thread
//! and the replay's side together) is a few chunks, the same for a flight four times as long.
//! A counting global allocator tracks the heap's peak above what the index of the log holds,
//! over every tick of two logs of the same chunks, one four times the other's length.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicI64, Ordering};

use controller::wire::{CommandMessage, Estimate, Sensors};
use graph::channels::Truth;
use graph::flight_log::{self, FinishedTick, FlightLog, Source, TickDigests};
use graph::replay::{StreamedTicks, TickSource};
use runtime::ledger::Stage;
use runtime::wire::Header;

struct PeakBytes;

// Every thread counts (the log's reader is a thread of its own); this binary runs one test.
static COUNTING: AtomicBool = AtomicBool::new(false);
static LIVE: AtomicI64 = AtomicI64::new(0);
static PEAK: AtomicI64 = AtomicI64::new(0);

fn grew(bytes: i64) {
    if COUNTING.load(Ordering::Relaxed) {
        let live = LIVE.fetch_add(bytes, Ordering::Relaxed) + bytes;
        PEAK.fetch_max(live, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for PeakBytes {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grew(layout.size() as i64);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        grew(-(layout.size() as i64));
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        grew(new_size as i64 - layout.size() as i64);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: PeakBytes = PeakBytes;

/// Ticks a chunk spans (0.1 s at 1 ms ticks).
const CHUNK_TICKS: u64 = 100;

/// A monitor's log of `chunks` chunks, every tick whole.
fn write_log(path: &std::path::Path, chunks: u64) {
    let mut log = FlightLog::with_chunk_seconds(path, Source::Monitor, CHUNK_TICKS as f64 * 0.001).expect("a log");
    for tick in 0..chunks * CHUNK_TICKS {
        let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, publish_ns: 1_000 + tick, ..Header::default() };
        log.sensors(&header, &Sensors { measured: [tick as f64 * 0.1; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
        log.truth(&header, &Truth { state: [tick as f64 / 3.0; 12], ..Truth::default() });
        log.estimate(&header, &Estimate { disturbance: [tick as f64 * 0.01; 4] });
        log.command(&header, &CommandMessage { thrusts: [tick as f64; 4], ..CommandMessage::default() });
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
            digests: TickDigests::default(),
        });
    }
    log.finish().expect("the log finishes");
}

/// The heap's peak, above what it held before, while every tick of the log at `path` is
/// streamed (its index made before: it is not the streaming's).
fn streaming_peak(path: &std::path::Path, ticks: u64) -> i64 {
    let index = flight_log::index(path).expect("the log indexes");
    LIVE.store(0, Ordering::Relaxed);
    PEAK.store(0, Ordering::Relaxed);
    COUNTING.store(true, Ordering::Relaxed);
    {
        let mut streamed = StreamedTicks::new(&index, ticks).expect("streams");
        for tick in 0..ticks {
            if tick % CHUNK_TICKS == 0 {
                // A replay slower than the reader, at every chunk: the reader is as far ahead
                // as it may go (its channel full) in both logs, so that the two peaks are the
                // same state, not however far the reader's thread happened to get.
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            let logged = streamed.logged(tick).expect("a tick");
            assert!(logged.row.is_some() && logged.truth.is_some() && logged.commands.len() == 1, "tick {tick}: {logged:?}");
        }
    }
    COUNTING.store(false, Ordering::Relaxed);
    PEAK.load(Ordering::Relaxed)
}

#[test]
fn a_replay_streaming_a_log_four_times_as_long_holds_no_more() {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("replay-memory-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a directory for the logs");
    let (short, long) = (dir.join("short.mcap"), dir.join("long.mcap"));
    write_log(&short, 25);
    write_log(&long, 100);
    let short_peak = streaming_peak(&short, 25 * CHUNK_TICKS);
    let long_peak = streaming_peak(&long, 100 * CHUNK_TICKS);
    let _ = std::fs::remove_dir_all(&dir);
    println!("peak while streaming: {short_peak} bytes for 2,500 ticks, {long_peak} for 10,000");
    // The same chunks: the same buffers, give or take a buffer's doubling as its chunks' varints
    // lengthen (0.96-1.24 x seen here). A stream that kept what it read would hold about four
    // times as much (checked: 18.3 MB against 5.2 MB when every tick is kept).
    assert!(short_peak > 0, "the streaming was counted");
    assert!(
        long_peak <= short_peak + short_peak / 2,
        "streaming 10,000 ticks held {long_peak} bytes at its peak, 2,500 ticks {short_peak}: it grows with the flight"
    );
}
