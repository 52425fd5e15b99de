//! The role processes' per-tick loops allocate nothing after start-up: a counting global
//! allocator counts every allocation made while a thread is inside its per-tick loop
//! (`runtime::role::in_hot_path`, entered after each role's first tick). The plant, observer,
//! controller and standby-controller loops of `graph::roles` run here as four threads over a
//! real iceoryx2 namespace, in lockstep — iceoryx2's loan, send, notify, receive, wait and
//! per-tick connection check included, the standby's adoption of the applied state, and the
//! plant's cooperative pauses (`--pause-every`, resumed as the bench's supervisor resumes them).
//!
//! iceoryx2 0.10's `ipc::Service` allocates an `Rc` per loaned sample; Kestrel's own service
//! type (`runtime::service::KestrelService`) recycles those blocks; the bare-send check below
//! would catch a regression to the plain `Rc` (one allocation per send).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

use controller::wire::Sensors;
use controller::LawKind;
use graph::channels::SENSORS;
use graph::roles::{run_controller, run_observer, PlantArgs, PlantRole};
use graph::Config;
use runtime::channel::{Delivery, Namespace, WaitStrategy};
use runtime::fault::{Fault, FaultAction};
use runtime::pipeline::{BoardReader, Mode, ProgressOf, TickReader};
use runtime::placement::{Priority, RolePlacement};
use runtime::protocol::{AckKind, ControlRequest, RequestKind, CONTROL, CONTROL_ACK};
use runtime::role::{in_hot_path, RoleArgs};
use runtime::wire::Header;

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
    let sender = node.sender(&SENSORS, Delivery::Blocking).expect("sender");
    let receiver = node.receiver(&SENSORS).expect("receiver");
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
    let dir = std::env::temp_dir().join(format!("kestrel-{run_id}"));
    std::fs::create_dir_all(&dir).expect("run directory");
    let mut config = Config::default();
    config.scenario.name = "s1".into();
    config.scenario.wind = Some(20.0);
    config.scenario.duration = Some(seconds);
    let write = |file: &str, text: String| {
        let path = dir.join(file);
        std::fs::write(&path, text).expect("written");
        path
    };
    let config_path = write("config.toml", config.to_toml());
    let active_setup = write("controller-1.toml", config.controller_setup(LawKind::Dsmndobc).to_toml());
    let standby_setup = write("controller-2.toml", config.controller_setup(LawKind::Smc).to_toml());
    let args = |config: &std::path::Path, generation: u64, following: bool| RoleArgs {
        run_id: run_id.clone(),
        mode: Mode::Lockstep,
        wait: WaitStrategy::Event,
        config: config.to_path_buf(),
        run_dir: dir.clone(),
        placement: RolePlacement { core: None, priority: Priority::Normal, lock_memory: false },
        generation,
        following,
        // A fault on the per-tick path: carrying out a stall allocates nothing either.
        faults: vec![Fault { tick: 100, action: FaultAction::Stall { ns: 1_000 }, if_active: false }],
    };
    // The supervisor's part: the tick board the plant writes.
    let node = Namespace::new(&run_id).expect("namespace").node("test-supervisor").expect("node");
    let board = TickReader::create(&node).expect("tick board");
    // And the progress boards the observer and the controllers write after every publish.
    let progress: Vec<BoardReader> = [ProgressOf::Observer, ProgressOf::Controller(1), ProgressOf::Controller(2)]
        .into_iter()
        .map(|of| BoardReader::create_progress(&node, of).expect("progress board"))
        .collect();
    let before = snapshot();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let plant_done = std::sync::atomic::AtomicBool::new(false);
    let plant_ready = std::sync::atomic::AtomicBool::new(false);
    let (ticks, pauses, resumed) = std::thread::scope(|scope| {
        // The supervisor's part of the start and of a pause: start the clock once the plant is
        // ready, resume each pause the plant announces.
        let (resumer_run, ready, done, plant_is_ready) = (run_id.clone(), ready_tx.clone(), &plant_done, &plant_ready);
        let resumer = scope.spawn(move || {
            let node = Namespace::new(&resumer_run).expect("namespace").node("test-resumer").expect("node");
            let control = node.sender(&CONTROL, Delivery::Lossy).expect("control");
            let acks = node.receiver(&CONTROL_ACK).expect("acks");
            ready.send(()).unwrap();
            let mut resumed = 0u64;
            let mut started = false;
            while !done.load(Ordering::SeqCst) {
                if !started && plant_is_ready.load(Ordering::SeqCst) {
                    control.send(Header::default(), ControlRequest::new(RequestKind::StartClock, 0)).expect("start the clock");
                    started = true;
                }
                while let Some((_, ack)) = acks.try_receive().expect("acks") {
                    if ack.kind() == Ok(AckKind::Paused) {
                        control.send(Header::default(), ControlRequest::new(RequestKind::Resume, 0)).expect("resume");
                        resumed += 1;
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            resumed
        });
        let (observer_args, ready) = (args(&config_path, 0, false), ready_tx.clone());
        let observer = scope.spawn(move || run_observer(&observer_args, None, |_| ready.send(()).unwrap()).expect("observer runs"));
        let (controller_args, ready) = (args(&active_setup, 1, false), ready_tx.clone());
        let controller = scope.spawn(move || run_controller(&controller_args, |_| ready.send(()).unwrap()).expect("controller runs"));
        // A standby following the applied state: the shadow's per-tick path too.
        let (standby_args, ready) = (args(&standby_setup, 2, true), ready_tx.clone());
        let standby = scope.spawn(move || run_controller(&standby_args, |_| ready.send(()).unwrap()).expect("standby runs"));
        // The plant starts once every other role's ports exist, and the clock once it is ready.
        for _ in 0..4 {
            ready_rx.recv().unwrap();
        }
        let plant_args = PlantArgs { standby: Some(2), pause_every: Some(400), ..PlantArgs::default() };
        let plant = PlantRole::new(&args(&config_path, 0, false), &plant_args)
            .expect("plant builds")
            .run(|_| plant_ready.store(true, Ordering::SeqCst))
            .expect("plant runs");
        plant_done.store(true, Ordering::SeqCst);
        observer.join().unwrap();
        controller.join().unwrap();
        standby.join().unwrap();
        (plant.ticks, plant.pauses, resumer.join().unwrap())
    });
    assert_eq!((pauses, resumed), (ticks.div_ceil(400), ticks.div_ceil(400)), "a pause before tick 0 and every 400 ticks, each resumed");
    assert_eq!(board.tick() + 1, ticks, "the tick board followed the plant");
    assert_eq!(board.published(), ticks, "and its sensors");
    for reader in &progress {
        assert!(reader.written() || reader.answered() > 0, "{reader:?}");
        assert!(reader.answered() >= ticks - 1, "every role's progress followed the plant: {reader:?}");
    }
    drop((board, progress, node));
    Namespace::cleanup(&run_id);
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(ticks, (seconds * 1000.0) as u64, "the whole flight ran");
    difference(&snapshot(), &before)
}

#[test]
fn per_tick_code_of_every_role_allocates_nothing_after_start_up() {
    // One test function: the counters are global.
    let bare = bare_sends(100);
    assert_eq!(bare.0.iter().sum::<u64>() + bare.1, 0, "a warmed-up send through KestrelService allocates nothing");

    let short = flight(1.0, "short");
    let long = flight(3.0, "long");
    let allocated = |counts: &(Vec<u64>, u64)| counts.0.iter().sum::<u64>() + counts.1;
    assert_eq!(allocated(&long), 0, "allocations inside the per-tick loops of a 3 s flight: {:?}", nonzero(&long));
    assert_eq!(allocated(&short), 0, "allocations inside the per-tick loops of a 1 s flight: {:?}", nonzero(&short));
}

/// (bytes, count) of the size classes that allocated.
fn nonzero(counts: &(Vec<u64>, u64)) -> Vec<(usize, u64)> {
    counts.0.iter().enumerate().filter(|(_, &n)| n > 0).map(|(class, &n)| (class * 8, n)).collect()
}
