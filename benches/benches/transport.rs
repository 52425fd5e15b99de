//! One iceoryx2 publish/receive of each message of a flight, in one process, over Kestrel's own
//! typed channels (`runtime::channel` on `KestrelService`, user header, the event service's
//! notify included): loan, write, send, notify, then the subscriber's receive and copy out.
//! The cost a hop adds before any scheduling; `kestrel bench` measures the hops between
//! processes, wake-ups included.
//!
//! The receiver only polls, so the notify wakes nobody and never fills a listener's socket.
//! The namespace is this process's own and is removed at the end.

use std::fmt::Debug;
use std::hint::black_box;

use criterion::{criterion_group, Criterion};
use graph::channels::{COMMAND, ESTIMATE, SENSORS, TRUTH};
use runtime::channel::{Channel, Delivery, Namespace};
use runtime::protocol::CONTROL;
use runtime::wire::Header;

fn run_id() -> String {
    format!("cb{}", std::process::id())
}

fn publish_receive<T: Debug + bytemuck::Pod + Default>(c: &mut Criterion, namespace: &Namespace, channel: &Channel<T>) {
    let node = namespace.node(&format!("bench-{}", channel.name())).expect("node");
    let sender = node.sender(channel, Delivery::Lossy).expect("sender");
    let receiver = node.polling_receiver(channel).expect("receiver");
    let name = format!("publish + receive: {} ({} B payload + {} B header)", channel.name(), size_of::<T>(), size_of::<Header>());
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
    publish_receive(c, &namespace, &SENSORS);
    publish_receive(c, &namespace, &TRUTH);
    publish_receive(c, &namespace, &ESTIMATE);
    publish_receive(c, &namespace, &COMMAND);
    publish_receive(c, &namespace, &CONTROL);
}

criterion_group!(benches, transport);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    Namespace::cleanup(&run_id());
    let leftovers = Namespace::leftovers(&run_id());
    assert!(leftovers.is_empty(), "the benches left shared memory behind: {leftovers:?}");
}
