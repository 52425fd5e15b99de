//! One iceoryx2 publish/receive of each message of ARCHITECTURE 2, in one process, over
//! Kestrel's own channels (`runtime::ipc` on `KestrelService`, user header, the event
//! service's notify included): loan, write, send, notify, then the subscriber's receive and copy
//! out. The cost a hop adds before any scheduling; `kestrel bench` measures the hops between
//! processes, wake-ups included (ARCHITECTURE 4).
//!
//! The receiver only polls, so the notify wakes nobody and never fills a listener's socket.
//! The namespace is this process's own and is removed at the end (IceoryxNotes: delete
//! `/dev/shm/<prefix>*` on teardown).

use std::fmt::Debug;
use std::hint::black_box;

use criterion::{criterion_group, Criterion};
use iceoryx2::prelude::ZeroCopySend;
use runtime::ipc::{Namespace, Receiver, Sender};
use runtime::messages::{CommandMessage, Control, Estimate, Header, Sensors, Truth};

fn run_id() -> String {
    format!("cb{}", std::process::id())
}

fn publish_receive<T: Debug + ZeroCopySend + Copy + Default + 'static>(c: &mut Criterion, namespace: &Namespace, channel: &str) {
    let run_id = &namespace.run_id;
    let node = namespace.node(&format!("bench-{channel}")).expect("node");
    let sender = Sender::<T>::new(&node, run_id, channel, false).expect("sender");
    let receiver = Receiver::<T>::polling(&node, run_id, channel).expect("receiver");
    let name = format!("publish + receive: {channel} ({} B payload + {} B header)", size_of::<T>(), size_of::<Header>());
    let mut tick = 0;
    c.bench_function(&name, |b| {
        b.iter(|| {
            tick += 1;
            sender.send(Header { tick, ..Header::default() }, T::default()).expect("send");
            black_box(receiver.try_receive().expect("receive").expect("the sample just sent"))
        })
    });
}

fn transport(c: &mut Criterion) {
    let namespace = Namespace::new(&run_id()).expect("namespace");
    publish_receive::<Sensors>(c, &namespace, "sensors");
    publish_receive::<Truth>(c, &namespace, "truth");
    publish_receive::<Estimate>(c, &namespace, "estimate");
    publish_receive::<CommandMessage>(c, &namespace, "command");
    publish_receive::<Control>(c, &namespace, "control");
}

criterion_group!(benches, transport);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    Namespace::cleanup(&run_id());
    let leftovers = Namespace::leftovers(&run_id());
    assert!(leftovers.is_empty(), "the benches left shared memory behind: {leftovers:?}");
}
