//! A channel that has as many writers (or readers) as it admits says so in its error's kind, read
//! from iceoryx2's enums (`IpcError::is_full`): a swap requester waits for a place on it then,
//! and every other failure is told at once.

use runtime::channel::{Channel, Delivery, Namespace};

const ONE_WRITER: Channel<u64> = Channel::new("one-writer", 1, 1);

#[test]
fn a_second_writer_of_a_one_writer_channel_is_told_the_channel_is_full() {
    let run_id = format!("full-channel-{}", std::process::id());
    Namespace::cleanup(&run_id);
    let namespace = Namespace::new(&run_id).expect("namespace");
    let node = namespace.node("writer").expect("node");
    let first = node.sender(&ONE_WRITER, Delivery::Lossy).expect("the first writer");
    let second = node.sender(&ONE_WRITER, Delivery::Lossy);
    let error = second.err().expect("a second writer of a one-writer channel is refused");
    assert!(error.is_full(), "the refusal says the channel is full: {error}");
    // Another failure is not a full channel: a reader, while the writer is there, of the
    // channel as another payload type.
    let other: Channel<[u64; 2]> = Channel::new("one-writer", 1, 1);
    let error = node.receiver(&other).err().expect("a channel opened with another payload type is refused");
    assert!(!error.is_full(), "an incompatible type is not a full channel: {error}");
    drop(first);
    drop(node);
    Namespace::cleanup(&run_id);
}
