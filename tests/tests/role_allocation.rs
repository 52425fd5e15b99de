//! The role processes' per-tick loops: what allocates, measured with a counting global
//! allocator while each thread is inside its per-tick loop (`runtime::roles::in_hot_path`).
//! The plant, observer and controller loops of `runtime::roles` run here as three threads over
//! a real iceoryx2 namespace, in lockstep.
//!
//! Kestrel's own per-tick code allocates nothing. iceoryx2 0.10 itself allocates one small
//! block per loaned sample (`Publisher::loan_uninit` wraps each chunk's shared state in an
//! `Rc`, `port/details/chunk_mut_shared_state.rs`), so a tick, with its four publishes (truth,
//! sensors, estimate, command), allocates exactly four such blocks. This test pins that down
//! exactly: it measures what a bare iceoryx2 send allocates, then shows that a longer flight
//! allocates only that, exactly once per publish per tick, and nothing else per tick.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use controller::LawKind;
use runtime::ipc::{Namespace, Receiver, Sender};
use runtime::messages::{Header, Sensors};
use runtime::roles::{in_hot_path, run_controller, run_observer, run_plant, Mode};
use runtime::Config;

/// Allocation counts by size class (bytes / 8, up to 4 KiB), while counting.
static BY_SIZE: [AtomicU64; 512] = [const { AtomicU64::new(0) }; 512];
static LARGE: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static MEASURING_BARE_SEND: Cell<bool> = const { Cell::new(false) };
}

struct CountingAllocator;

fn count(layout: Layout) {
    if in_hot_path() || MEASURING_BARE_SEND.with(|m| m.get()) {
        match BY_SIZE.get(layout.size() / 8) {
            Some(slot) => slot.fetch_add(1, Ordering::Relaxed),
            None => LARGE.fetch_add(1, Ordering::Relaxed),
        };
    }
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(layout);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count(Layout::from_size_align(new_size, layout.align()).unwrap_or(layout));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn snapshot() -> (Vec<u64>, u64) {
    (BY_SIZE.iter().map(|c| c.load(Ordering::SeqCst)).collect(), LARGE.load(Ordering::SeqCst))
}

fn difference(after: &(Vec<u64>, u64), before: &(Vec<u64>, u64)) -> (Vec<u64>, u64) {
    (after.0.iter().zip(&before.0).map(|(a, b)| a - b).collect(), after.1 - before.1)
}

/// Allocations of `sends` bare iceoryx2 publishes, by size class.
fn bare_sends(sends: u64) -> (Vec<u64>, u64) {
    let run_id = format!("alloc-bare-{}", std::process::id());
    Namespace::cleanup(&run_id);
    let namespace = Namespace::new(&run_id).expect("namespace");
    let node = namespace.node("bare").expect("node");
    let sender = Sender::<Sensors>::new(&node, &run_id, "sensors", true).expect("sender");
    let receiver = Receiver::<Sensors>::new(&node, &run_id, "sensors").expect("receiver");
    for tick in 0..10 {
        sender.send(Header { tick, ..Header::default() }, Sensors::default()).expect("send");
        while receiver.try_receive().expect("receive").is_some() {}
    }
    let before = snapshot();
    MEASURING_BARE_SEND.with(|m| m.set(true));
    for tick in 10..10 + sends {
        sender.send(Header { tick, ..Header::default() }, Sensors::default()).expect("send");
        while receiver.try_receive().expect("receive").is_some() {}
    }
    MEASURING_BARE_SEND.with(|m| m.set(false));
    let result = difference(&snapshot(), &before);
    drop((sender, receiver, node));
    Namespace::cleanup(&run_id);
    result
}

/// Hot-path allocations of one lockstep flight of `seconds`, by size class.
fn flight(seconds: f64, name: &str) -> (Vec<u64>, u64) {
    let run_id = format!("alloc-{name}-{}", std::process::id());
    Namespace::cleanup(&run_id);
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(seconds);
    let before = snapshot();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let ticks = std::thread::scope(|scope| {
        let observer = {
            let (config, run_id, ready) = (&config, &run_id, ready_tx.clone());
            scope.spawn(move || run_observer(config, run_id, Mode::Lockstep, || ready.send(()).unwrap()))
        };
        let controller = {
            let (config, run_id, ready) = (&config, &run_id, ready_tx.clone());
            scope.spawn(move || run_controller(config, LawKind::Dsmndobc, 1, run_id, Mode::Lockstep, || ready.send(()).unwrap()))
        };
        ready_rx.recv().unwrap();
        ready_rx.recv().unwrap();
        let plant = run_plant(&config, LawKind::Dsmndobc, &run_id, Mode::Lockstep, || {}).expect("plant runs");
        observer.join().unwrap().expect("observer runs");
        controller.join().unwrap().expect("controller runs");
        plant.ticks
    });
    Namespace::cleanup(&run_id);
    assert_eq!(ticks, (seconds * 1000.0) as u64, "the whole flight ran");
    difference(&snapshot(), &before)
}

#[test]
fn per_tick_allocations_are_only_iceoryx2s_one_per_loaned_sample() {
    // One test function: the counters are global.
    let bare = bare_sends(100);
    let per_send: Vec<(usize, u64)> = bare.0.iter().enumerate().filter(|(_, &n)| n > 0).map(|(s, &n)| (s, n)).collect();
    assert_eq!(bare.1, 0, "a bare send makes no large allocation");
    assert_eq!(per_send.len(), 1, "a bare send allocates in one size class: {per_send:?}");
    let (loan_class, loans) = per_send[0];
    assert_eq!(loans, 100, "iceoryx2 0.10 allocates exactly once per loaned sample");

    let short = flight(1.0, "short");
    let long = flight(3.0, "long");
    let extra_ticks = 2000;
    let publishes_per_tick = 4;
    for class in 0..BY_SIZE.len() {
        let growth = long.0[class] as i64 - short.0[class] as i64;
        if class == loan_class {
            assert_eq!(growth, publishes_per_tick * extra_ticks, "one loan allocation per publish per tick");
        } else {
            assert_eq!(growth, 0, "Kestrel's per-tick code allocates nothing ({} bytes grew by {growth})", class * 8);
        }
    }
    assert_eq!(long.1, short.1, "no large allocation per tick");
}
