//! One message of a channel as it crosses the link (docs/architecture.md §13): the header's nine
//! 64-bit fields in little-endian order, then the payload's bytes as they are in memory. Both
//! hosts must run the same build of Kestrel (the payload is the writer's `#[repr(C)]` layout);
//! a length that is not the channel's is refused, never reinterpreted.

use bytemuck::Pod;
use runtime::wire::Header;

/// Bytes of an encoded header.
pub const HEADER_BYTES: usize = 9 * 8;

/// Bytes of one message of payload type `T`.
pub const fn frame_len<T>() -> usize {
    HEADER_BYTES + std::mem::size_of::<T>()
}

/// Write `header` and `payload` into `buffer` (cleared first; its capacity is reused, so that a
/// bridge allocates nothing here once the buffer has grown to a message).
pub fn encode<T: Pod>(header: &Header, payload: &T, buffer: &mut Vec<u8>) {
    buffer.clear();
    for field in [
        header.tick,
        header.sim_time.to_bits(),
        header.generation,
        header.flags,
        header.scheduled_ns,
        header.wake_ns,
        header.receive_ns,
        header.publish_ns,
        header.previous_receive_ns,
    ] {
        buffer.extend_from_slice(&field.to_le_bytes());
    }
    buffer.extend_from_slice(bytemuck::bytes_of(payload));
}

/// The header and payload in `bytes`, or None if `bytes` is not one message of `T`.
pub fn decode<T: Pod>(bytes: &[u8]) -> Option<(Header, T)> {
    if bytes.len() != frame_len::<T>() {
        return None;
    }
    let field = |i: usize| u64::from_le_bytes(bytes[i * 8..i * 8 + 8].try_into().expect("8 bytes"));
    let header = Header {
        tick: field(0),
        sim_time: f64::from_bits(field(1)),
        generation: field(2),
        flags: field(3),
        scheduled_ns: field(4),
        wake_ns: field(5),
        receive_ns: field(6),
        publish_ns: field(7),
        previous_receive_ns: field(8),
    };
    Some((header, bytemuck::pod_read_unaligned(&bytes[HEADER_BYTES..])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_comes_back_bit_for_bit() {
        let header = Header {
            tick: 7,
            sim_time: 0.007,
            generation: 2,
            flags: 9,
            scheduled_ns: 1,
            wake_ns: 2,
            receive_ns: 3,
            publish_ns: 4,
            previous_receive_ns: 5,
        };
        let payload = [1.5f64, f64::NAN, -0.0];
        let mut buffer = Vec::new();
        encode(&header, &payload, &mut buffer);
        assert_eq!(buffer.len(), frame_len::<[f64; 3]>());
        let (back, values): (Header, [f64; 3]) = decode(&buffer).expect("one message");
        assert_eq!(back, header);
        assert_eq!(values.map(f64::to_bits), payload.map(f64::to_bits));
        assert!(decode::<[f64; 4]>(&buffer).is_none(), "a length of another type is refused");
    }
}
