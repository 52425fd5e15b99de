//! The flight log's writer and reader together: what is written reads back bit for bit, and
//! every kind of damage or cut is refused or read as partial, as documented.

use super::*;

/// Ticks of the small log, and ticks per chunk (a chunk of 0.01 s at dt = 0.001 s).
const SMALL_TICKS: u64 = 40;
const SMALL_CHUNK_TICKS: u64 = 10;

fn temp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("kestrel-flight-log-{name}-{}.mcap", std::process::id()))
}

/// Log `ticks` ticks of every channel (an event at tick 3) into `log`.
fn log_ticks(log: &mut FlightLog, ticks: std::ops::Range<u64>) {
    for tick in ticks {
        let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, publish_ns: 1000 + tick, ..Header::default() };
        log.sensors(&header, &Sensors { measured: [tick as f64 * 0.1; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
        log.truth(&header, &Truth { state: [tick as f64 / 3.0; 12], ..Truth::default() });
        log.estimate(&header, &Estimate { disturbance: [tick as f64 * 0.01; 4] });
        log.command(&header, &CommandMessage { thrusts: [tick as f64; 4], ..CommandMessage::default() });
        if tick == 3 {
            log.event(&header, &ControlAck { kind: AckKind::Swapped as u64, tick, generation: 2, ..ControlAck::default() });
        }
        log.finished_tick(&FinishedTick {
            tick,
            sim_time: Some(header.sim_time),
            missed: tick == 5,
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
}

fn flight_info() -> FlightInfo {
    FlightInfo::new("1-abc", "realtime", 7, "seed = 7\n".into()).started_at(1_798_000_000_123_456_789)
}

fn controller_info() -> ControllerInfo {
    ControllerInfo { generation: 1, program: "dsmndobc".into(), setup: "law = \"dsmndobc\"\n".into() }
}

/// A monitor log with its metadata records, as the monitor begins one.
fn monitor_log(path: &Path) -> FlightLog {
    let mut log = FlightLog::with_chunk_seconds(path, Source::Monitor, SMALL_CHUNK_TICKS as f64 * 0.001).expect("created");
    log.metadata(FLIGHT_METADATA, flight_info().to_entries());
    log.metadata(&controller_metadata(1), controller_info().to_entries());
    log.attachment("config.toml", "application/toml", b"seed = 7\n");
    log
}

/// A finished monitor log of [`SMALL_TICKS`] ticks in chunks of [`SMALL_CHUNK_TICKS`].
fn small_log(path: &Path) -> Vec<u8> {
    let mut log = monitor_log(path);
    log_ticks(&mut log, 0..SMALL_TICKS);
    log.finish().expect("finished");
    let bytes = std::fs::read(path).expect("written");
    let _ = std::fs::remove_file(path);
    bytes
}

/// The record of the file, whichever kind, that holds byte `at`.
fn record_holding(bytes: &[u8], at: usize) -> String {
    let mut offset = MAGIC.len();
    while offset + RECORD_HEADER <= bytes.len() {
        let length = u64::from_le_bytes(bytes[offset + 1..offset + 9].try_into().unwrap()) as usize;
        if at < offset + RECORD_HEADER + length {
            return format!("record of kind {:#04x} at {offset}", bytes[offset]);
        }
        offset += RECORD_HEADER + length;
    }
    "the magic bytes".into()
}

/// A generation that appears mid-chunk (its first command) has its metadata written when
/// that chunk closes, not at once: the chunks still end at their last ticks and their time
/// ranges do not overlap, and the metadata is in the log.
#[test]
fn metadata_that_comes_mid_chunk_waits_for_the_chunk_to_close() {
    let path = temp("metadata-mid-chunk");
    let mut log = monitor_log(&path);
    log_ticks(&mut log, 0..3);
    log.metadata(&controller_metadata(2), ControllerInfo { generation: 2, ..controller_info() }.to_entries());
    log_ticks(&mut log, 3..SMALL_TICKS);
    log.finish().expect("finished");
    let bytes = std::fs::read(&path).expect("written");
    let _ = std::fs::remove_file(&path);
    let summary = mcap::Summary::read(&bytes).expect("the summary reads").expect("there is one");
    let chunks: Vec<_> = summary.chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty()).collect();
    assert_eq!(chunks.len() as u64, SMALL_TICKS / SMALL_CHUNK_TICKS, "a chunk per {SMALL_CHUNK_TICKS} ticks, none split");
    for pair in chunks.windows(2) {
        assert!(pair[1].message_start_time > pair[0].message_end_time, "overlapping chunks: {pair:?}");
    }
    let record = parse(Path::new("mid.mcap"), &bytes).expect("reads");
    assert!(record.metadata.contains_key(&controller_metadata(2)), "{:?}", record.metadata.keys());
    assert_eq!(record.ledger.len() as u64, SMALL_TICKS);
}

/// A flipped byte at every position of a small log — every record of the data section, every
/// chunk, message index, chunk index, schema, channel, statistics and summary offset, the
/// footer and both magics — is refused with the file and an offset inside it. No flip is
/// accepted: every byte of a finished log is covered by a CRC (a chunk's, the data
/// section's or the summary's) or is itself compared (a CRC, the magic bytes).
#[test]
fn every_flipped_byte_anywhere_is_refused_with_file_and_offset() {
    let good = small_log(&temp("flips"));
    let named = Path::new("damaged.mcap");
    let record = parse(named, &good).expect("the intact log reads");
    assert!(record.partial.is_none(), "the intact log is whole");
    assert_eq!(record.ledger.len() as u64, SMALL_TICKS);
    let summary = mcap::Summary::read(&good).expect("the summary reads").expect("there is one");
    // The metadata records close the chunk of the schemas and channels: it holds no message.
    let message_chunks = summary.chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty()).count();
    assert_eq!(summary.chunk_indexes.len(), message_chunks + 1, "the first chunk holds the declarations alone");
    assert_eq!(message_chunks as u64, SMALL_TICKS / SMALL_CHUNK_TICKS, "a chunk per {SMALL_CHUNK_TICKS} ticks");
    let mut accepted = Vec::new();
    for pattern in [0xa5u8, 0x01, 0x80] {
        for at in 0..good.len() {
            let mut bytes = good.clone();
            bytes[at] ^= pattern;
            match parse(named, &bytes) {
                Err(FlightLogError::Damaged { path, offset, problem }) => {
                    assert_eq!(path, "damaged.mcap");
                    assert!(offset <= bytes.len() as u64, "byte {at} ^ {pattern:#04x}: offset {offset} inside the file: {problem}");
                }
                Err(other) => panic!("byte {at} ^ {pattern:#04x}: {other}"),
                Ok(_) => accepted.push(format!("byte {at} ^ {pattern:#04x} ({})", record_holding(&good, at))),
            }
        }
    }
    assert!(accepted.is_empty(), "{} flips accepted: {}", accepted.len(), accepted.join(", "));
}

/// A log cut at every length is either refused (shorter than the magic bytes) or a partial
/// record of every tick of its complete chunks, and of nothing after; never a panic.
#[test]
fn a_cut_at_any_length_is_an_error_or_a_partial_record_up_to_the_last_complete_chunk() {
    let good = small_log(&temp("cuts"));
    let named = Path::new("cut.mcap");
    let summary = mcap::Summary::read(&good).expect("the summary reads").expect("there is one");
    // The chunks of messages (the first holds only the declarations: the metadata closed it).
    let message_chunks: Vec<_> = summary.chunk_indexes.iter().filter(|c| !c.message_index_offsets.is_empty()).collect();
    let chunk_ends: Vec<usize> = message_chunks.iter().map(|c| (c.chunk_start_offset + c.chunk_length) as usize).collect();
    // The data section ends with the data end record, 13 bytes before the summary.
    let data_end = mcap::read::footer(&good).expect("footer").summary_start as usize - 13;
    let full = parse(named, &good).expect("whole");
    for cut in 0..good.len() {
        let bytes = &good[..cut];
        match parse(named, bytes) {
            Err(FlightLogError::Damaged { offset, .. }) => {
                assert!(cut < MAGIC.len(), "a cut at {cut}, past the magic bytes, is partial, not refused");
                assert_eq!(offset, 0);
            }
            Err(other) => panic!("cut at {cut}: {other}"),
            Ok(record) => {
                let partial = record.partial.clone().unwrap_or_else(|| panic!("cut at {cut}: read as whole"));
                let chunks = chunk_ends.iter().filter(|end| **end <= cut).count() as u64;
                let expected = if cut >= data_end { Some(SMALL_TICKS - 1) } else { (chunks > 0).then(|| chunks * SMALL_CHUNK_TICKS - 1) };
                assert_eq!(partial.last_tick, expected, "cut at {cut}: {}", partial.why);
                assert!(partial.offset <= cut as u64, "cut at {cut}: read up to {}", partial.offset);
                let held = expected.map_or(0, |t| t as usize + 1);
                assert_eq!(record.ledger, full.ledger[..held], "cut at {cut}: the ledger rows of the ticks held");
                assert_eq!(record.truth, full.truth[..held], "cut at {cut}: the truth of the ticks held");
                assert_eq!(record.sensors, full.sensors[..held], "cut at {cut}: the sensors of the ticks held");
                assert_eq!(record.command, full.command[..held], "cut at {cut}");
                assert_eq!(record.estimate, full.estimate[..held], "cut at {cut}");
                assert_eq!(record.events.len(), usize::from(held > 3), "cut at {cut}: the event of tick 3 with its tick");
                if cut > MAGIC.len() && cut < data_end {
                    assert!(
                        partial.why.contains("the writer did not finish") || partial.why.contains("cut inside"),
                        "cut at {cut}: {}",
                        partial.why
                    );
                }
            }
        }
    }
    let at_a_chunk_end = parse(named, &good[..chunk_ends[1] + 100]).expect("partial");
    let partial = at_a_chunk_end.partial.expect("partial");
    assert!(partial.why.starts_with("cut inside"), "{}", partial.why);
    // Right after a chunk and its message indexes: the writer stopped between chunks.
    let between = message_chunks[1].chunk_start_offset as usize;
    let partial = parse(named, &good[..between]).expect("partial").partial.expect("partial");
    assert_eq!(partial.why, "the writer did not finish (the log ends inside the data section)");
    assert_eq!(partial.last_tick, Some(SMALL_CHUNK_TICKS - 1));
}

/// The log of a writer that died (a SIGKILL: nothing flushed after its last closed chunk; a
/// power cut: the blocks after it read as zeros) reads up to its last closed chunk.
#[test]
fn a_log_whose_writer_died_reads_up_to_its_last_closed_chunk() {
    let path = temp("died");
    let mut log = monitor_log(&path);
    log_ticks(&mut log, 0..25);
    // Killed: no destructor runs, so the writer neither flushes nor finishes.
    std::mem::forget(log);
    let bytes = std::fs::read(&path).expect("the log");
    let record = read(&path).expect("a partial log reads");
    let partial = record.partial.clone().expect("partial");
    assert_eq!(partial.last_tick, Some(19), "the ticks of the two closed chunks: {}", partial.why);
    assert_eq!(record.ledger.len(), 20);
    assert_eq!(record.truth.len(), 20);
    assert!(partial.why.starts_with("the writer did not finish"), "{}", partial.why);
    // What reproduces the flight is written before its first message, and stays.
    assert_eq!(FlightInfo::of(&record), Ok(Some(flight_info())));
    assert_eq!(ControllerInfo::all(&record), Ok(vec![controller_info()]));
    assert_eq!(record.attachments.get("config.toml"), Some(&("application/toml".to_string(), b"seed = 7\n".to_vec())));
    let mut zeros = bytes.clone();
    zeros.extend_from_slice(&[0; 4096]);
    let power_cut = parse(&path, &zeros).expect("a partial log reads");
    assert_eq!(power_cut.partial.as_ref().and_then(|p| p.last_tick), Some(19));
    let mut zeros = bytes[..partial.offset as usize].to_vec();
    zeros.extend_from_slice(&[0; 5000]);
    let power_cut = parse(&path, &zeros).expect("a partial log reads").partial.expect("partial");
    assert!(power_cut.why.contains("zero bytes"), "{}", power_cut.why);
    assert_eq!(power_cut.last_tick, Some(19));
    // In process (`kestrel sim --flight-log`) a tick ends with its command.
    let mut log = FlightLog::with_chunk_seconds(&path, Source::InProcess, SMALL_CHUNK_TICKS as f64 * 0.001).expect("created");
    for tick in 0..25u64 {
        let header = Header { tick, sim_time: tick as f64 * 0.001, generation: 1, ..Header::default() };
        log.sensors(&header, &Sensors::default());
        log.truth(&header, &Truth::default());
        log.estimate(&header, &Estimate::default());
        log.command(&header, &CommandMessage::default());
    }
    std::mem::forget(log);
    let record = read(&path).expect("a partial log reads");
    assert_eq!(record.partial.and_then(|p| p.last_tick), Some(19));
    assert_eq!((record.sensors.len(), record.truth.len(), record.estimate.len(), record.command.len()), (20, 20, 20, 20));
    let _ = std::fs::remove_file(&path);
}

/// A small log with a shadow's command of tick 9 logged after the chunk of ticks 0-9 closed
/// (a late answer, as a monitor logs it when it comes): it is in the next chunk.
fn small_log_with_a_late_command(path: &Path) -> Vec<u8> {
    let mut log = monitor_log(path);
    log_ticks(&mut log, 0..SMALL_CHUNK_TICKS);
    let late = Header { tick: SMALL_CHUNK_TICKS - 1, sim_time: 0.009, generation: 2, ..Header::default() };
    log_ticks(&mut log, SMALL_CHUNK_TICKS..SMALL_CHUNK_TICKS + 1);
    log.command(&late, &CommandMessage { thrusts: [9.5; 4], ..CommandMessage::default() });
    log_ticks(&mut log, SMALL_CHUNK_TICKS + 1..SMALL_TICKS);
    log.finish().expect("finished");
    let bytes = std::fs::read(path).expect("written");
    let _ = std::fs::remove_file(path);
    bytes
}

/// [`index`] and [`Chunks`] read what [`read`] reads: the same facts (events, metadata,
/// attachments, topics, counts, coverage, where a partial log ends) and, chunk after chunk, the
/// same messages in the same order; of a whole log and of one cut at every length; and each
/// chunk's least tick is the least tick of its messages (the late command's, for the chunk
/// that holds it).
#[test]
fn the_index_and_its_chunks_read_what_a_whole_read_does() {
    let path = temp("index");
    let good = small_log_with_a_late_command(&path);
    let mut spans_of_the_whole = Vec::new();
    for cut in (MAGIC.len() + 1..=good.len()).step_by(7).chain([good.len()]) {
        std::fs::write(&path, &good[..cut]).expect("written");
        let whole = read(&path).expect("reads");
        let index = index(&path).expect("indexes");
        let facts = &index.facts;
        assert_eq!(facts.events, whole.events, "cut at {cut}");
        assert_eq!(facts.metadata, whole.metadata, "cut at {cut}");
        assert_eq!(facts.attachments, whole.attachments, "cut at {cut}");
        assert_eq!(facts.topics, whole.topics, "cut at {cut}");
        assert_eq!(facts.messages_per_topic, whole.messages_per_topic, "cut at {cut}");
        assert_eq!(facts.partial, whole.partial, "cut at {cut}");
        assert_eq!(facts.coverage, whole.coverage, "cut at {cut}");
        assert!(facts.ledger.is_empty() && facts.truth.is_empty() && facts.command.is_empty(), "cut at {cut}: the index keeps no tick");
        let mut streamed = FlightRecord::default();
        for chunk in index.chunks().expect("chunks") {
            let (span, messages) = chunk.expect("a chunk reads");
            let ticks = messages.ledger.iter().map(|m| m.tick).chain(messages.command.iter().map(|m| m.header.tick));
            assert_eq!(
                span.least_tick,
                ticks.min().filter(|_| !messages.ledger.is_empty() || !messages.command.is_empty()),
                "cut at {cut}"
            );
            streamed.ledger.extend(messages.ledger);
            streamed.sensors.extend(messages.sensors);
            streamed.truth.extend(messages.truth);
            streamed.estimate.extend(messages.estimate);
            streamed.command.extend(messages.command);
            streamed.events.extend(messages.events);
        }
        assert_eq!(streamed.ledger, whole.ledger, "cut at {cut}");
        assert_eq!(streamed.sensors, whole.sensors, "cut at {cut}");
        assert_eq!(streamed.truth, whole.truth, "cut at {cut}");
        assert_eq!(streamed.estimate, whole.estimate, "cut at {cut}");
        assert_eq!(streamed.command, whole.command, "cut at {cut}");
        assert_eq!(streamed.events, whole.events, "cut at {cut}");
        if cut == good.len() {
            spans_of_the_whole = index.chunks.clone();
        }
    }
    let _ = std::fs::remove_file(&path);
    // The late command of tick 9 is in the chunk of ticks 10-19, which therefore starts at 9.
    let least: Vec<Option<u64>> = spans_of_the_whole.iter().map(|s| s.least_tick).collect();
    assert_eq!(least, [None, Some(0), Some(SMALL_CHUNK_TICKS - 1), Some(20), Some(30)], "{spans_of_the_whole:?}");
}

/// A log changed on disk after it was indexed (written over in place) is refused when its
/// chunks are read again, naming the file and the chunk: the second read checks every chunk's
/// CRC as the first did.
#[test]
fn a_log_changed_after_its_index_is_refused_when_its_chunks_are_read() {
    let path = temp("changed");
    let good = small_log(&path);
    std::fs::write(&path, &good).expect("written");
    let index = index(&path).expect("indexes");
    let chunk = index.chunks[2];
    let mut bytes = good.clone();
    bytes[(chunk.offset + chunk.length / 2) as usize] ^= 0x5a;
    // In place: the index's descriptor reads the same file.
    std::fs::OpenOptions::new().write(true).open(&path).and_then(|mut f| std::io::Write::write_all(&mut f, &bytes)).expect("written over");
    let read: Vec<_> = index.chunks().expect("chunks").collect();
    let _ = std::fs::remove_file(&path);
    assert!(read[0].is_ok() && read[1].is_ok(), "the chunks before the change read");
    match &read[2] {
        Err(FlightLogError::Damaged { path: named, offset, problem }) => {
            assert_eq!(named, &path.display().to_string());
            assert_eq!(*offset, chunk.offset, "{problem}");
        }
        other => panic!("the changed chunk: {other:?}"),
    }
}

/// The ticks a replay reads streamed from the file are those it reads from the record read
/// whole, tick by tick: every message of each, the late command of tick 9 included.
#[test]
fn streamed_ticks_are_the_ticks_of_the_record_read_whole() {
    use crate::replay::{RecordTicks, StreamedTicks, TickSource};
    let path = temp("streamed-ticks");
    let good = small_log_with_a_late_command(&path);
    std::fs::write(&path, &good).expect("written");
    let whole = read(&path).expect("reads");
    let index = index(&path).expect("indexes");
    let mut from_record = RecordTicks::new(&whole);
    let mut streamed = StreamedTicks::new(&index, SMALL_TICKS).expect("streams");
    for tick in 0..SMALL_TICKS + 3 {
        let a = format!("{:?}", from_record.logged(tick).expect("a tick"));
        let b = format!("{:?}", streamed.logged(tick).expect("a tick"));
        assert_eq!(a, b, "tick {tick}");
        // Asked again, the same.
        assert_eq!(b, format!("{:?}", streamed.logged(tick).expect("a tick")), "tick {tick} again");
    }
    let late = streamed.logged(SMALL_TICKS + 3).expect("after the end");
    assert!(late.row.is_none() && late.commands.is_empty(), "nothing after the log's end");
    let mut streamed = StreamedTicks::new(&index, SMALL_TICKS).expect("streams");
    let tick_9 = streamed.logged(SMALL_CHUNK_TICKS - 1).expect("tick 9");
    assert_eq!(tick_9.commands.iter().map(|c| c.header.generation).collect::<Vec<_>>(), [1, 2], "the late command is tick 9's");
    assert!(streamed.logged(0).is_err(), "an earlier tick after a later one is refused");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_doubled_log_is_refused_at_the_end_of_its_first_copy() {
    let good = small_log(&temp("doubled"));
    let doubled = [good.clone(), good.clone()].concat();
    match parse(Path::new("doubled.mcap"), &doubled) {
        Err(FlightLogError::Damaged { offset, problem, .. }) => {
            assert_eq!(offset, good.len() as u64, "{problem}");
            assert!(problem.contains("follow the closing magic"), "{problem}");
        }
        other => panic!("a doubled log: {other:?}"),
    }
    let appended = [good.as_slice(), b"x"].concat();
    assert!(parse(Path::new("appended.mcap"), &appended).is_err(), "one byte after the closing magic is refused");
}

/// A log of an earlier Kestrel (JSON messages of JSON Schemas) is refused, naming the
/// channel's encoding, not read as damaged protobuf.
#[test]
fn a_json_log_of_an_earlier_kestrel_is_refused_naming_its_encoding() {
    let mut writer = mcap::WriteOptions::new()
        .profile("")
        .compression(Some(mcap::Compression::Zstd))
        .create(std::io::Cursor::new(Vec::new()))
        .expect("a writer");
    let schema = writer.add_schema("kestrel.Truth", "jsonschema", b"{}").expect("a schema");
    let channel = writer.add_channel(schema, "/truth", "json", &BTreeMap::new()).expect("a channel");
    let header = mcap::records::MessageHeader { channel_id: channel, sequence: 0, log_time: 0, publish_time: 0 };
    writer.write_to_known_channel(&header, br#"{"header": {"tick": 0}}"#).expect("a message");
    writer.finish().expect("finished");
    let bytes = writer.into_inner().into_inner();
    match parse(Path::new("old.mcap"), &bytes) {
        Err(FlightLogError::Damaged { path, problem, .. }) => {
            assert_eq!(path, "old.mcap");
            assert!(problem.contains("message encoding \"json\"") && problem.contains("earlier Kestrel"), "{problem}");
        }
        other => panic!("a JSON log: {other:?}"),
    }
}

/// A FIFO is refused without blocking (nobody writes into it), a device without being read,
/// each named by its path.
#[test]
fn a_fifo_or_a_device_is_refused_at_once() {
    let dir = std::env::temp_dir().join(format!("kestrel-flight-log-fifo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let fifo = dir.join("flight.mcap");
    let name = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo with a NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0, "mkfifo");
    let link = dir.join("zero.mcap");
    std::os::unix::fs::symlink("/dev/zero", &link).expect("symlink");
    for (path, kind) in [
        (fifo.as_path(), "a FIFO"),
        (Path::new("/dev/zero"), "a character device"),
        (link.as_path(), "a character device"),
        (dir.as_path(), "a directory"),
    ] {
        let started = std::time::Instant::now();
        match read(path) {
            Err(e @ FlightLogError::Refused { .. }) => {
                let message = e.to_string();
                assert!(message.contains(&path.display().to_string()) && message.contains(kind), "{message}");
            }
            other => panic!("{}: {other:?}", path.display()),
        }
        assert!(started.elapsed() < std::time::Duration::from_secs(1), "{} refused at once", path.display());
    }
    // A (sparse) file larger than any flight log is refused before it is read.
    let large = dir.join("large.mcap");
    File::create(&large).and_then(|f| f.set_len(MAX_LOG_BYTES + 1)).expect("a sparse file");
    match read(&large) {
        Err(e @ FlightLogError::Refused { .. }) => assert!(e.to_string().contains("more than any flight log"), "{e}"),
        other => panic!("a file too large: {other:?}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every channel's schema is a FileDescriptorSet that holds the message it names, and the
/// channel's messages decode as that message (the Foxglove ones as the SDK's types); a NaN
/// reads back as the NaN written.
#[test]
fn every_message_reads_back_bit_for_bit_and_its_schema_names_a_message_of_its_descriptor_set() {
    let path = std::env::temp_dir().join(format!("kestrel-flight-log-unit-{}.mcap", std::process::id()));
    let mut log = FlightLog::create(&path, Source::Monitor).expect("created");
    let header = Header { tick: 1, sim_time: 0.001, generation: 1, publish_ns: 42, ..Header::default() };
    log.sensors(&header, &Sensors { measured: [0.5; 12], applied_thrusts: [4.0; 4], applied_filter_state: [0.5; 4] });
    log.truth(&header, &Truth { state: [0.25; 12], disturbance: [f64::NAN, 1.0, 2.0, 3.0, 4.0, 5.0], ground_effect: 1.0, on_ground: 0 });
    log.estimate(&header, &Estimate { disturbance: [0.1; 4] });
    log.reference(header.sim_time, header.publish_ns, &[1.0, 2.0, 3.0], 0.5);
    log.command(&header, &CommandMessage::default());
    log.event(&header, &ControlAck { kind: 99, tick: 1, ..ControlAck::default() });
    log.finished_tick(&FinishedTick {
        tick: 1,
        sim_time: Some(header.sim_time),
        missed: false,
        safe_command: false,
        platform_miss: false,
        host_miss: false,
        applied_generation: Some(1),
        tracked: true,
        saturated: false,
        latency_ns: &[7; Stage::COUNT],
        digests: TickDigests::default(),
    });
    log.finish().expect("finished");
    let record = read(&path).expect("reads back");
    let bytes = std::fs::read(&path).expect("written");
    let _ = std::fs::remove_file(&path);
    assert_eq!(record.topics, TOPICS.map(String::from).to_vec());
    assert!(record.truth[0].disturbance.x.is_nan(), "a NaN reads back as NaN");
    assert_eq!(record.truth[0].disturbance_array()[1..], [1.0, 2.0, 3.0, 4.0, 5.0]);
    assert_eq!(record.truth[0].state.to_array(), [0.25; 12]);
    assert_eq!(record.sensors[0].measured.to_array(), [0.5; 12]);
    assert_eq!(record.events[0].name, "kind 99", "an unknown kind is named by its number");
    assert_eq!(record.ledger[0].latency_ns.to_array(), [7; Stage::COUNT]);
    assert_eq!(record.ledger[0].applied_generation, Some(1));
    let summary = mcap::Summary::read(&bytes).expect("a summary").expect("one");
    let mut topics_seen = BTreeSet::new();
    for channel in summary.channels.values() {
        let schema = channel.schema.as_ref().expect("a schema");
        assert_eq!((schema.encoding.as_str(), channel.message_encoding.as_str()), ("protobuf", "protobuf"), "{}", channel.topic);
        let set = prost_types::FileDescriptorSet::decode(&schema.data[..]).expect("a FileDescriptorSet");
        let (package, message) = schema.name.rsplit_once('.').expect("a full name");
        assert!(
            set.file.iter().any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == message)),
            "{}: the descriptor set holds {}",
            channel.topic,
            schema.name
        );
        topics_seen.insert(channel.topic.clone());
    }
    assert_eq!(topics_seen.len(), FIXED_CHANNELS, "every channel has its schema");
    let mut drawn = BTreeSet::new();
    for message in mcap::MessageStream::new(&bytes).expect("a stream") {
        let message = message.expect("a message");
        let topic = message.channel.topic.as_str();
        let data = &message.data[..];
        match message.channel.schema.as_ref().expect("a schema").name.as_str() {
            "foxglove.FrameTransform" => {
                let pose = FrameTransform::decode(data).expect("a FrameTransform");
                assert_eq!(pose.parent_frame_id, "world", "{topic}");
                if topic == POSE_TOPIC {
                    assert_eq!(pose.translation.map(|t| t.z), Some(0.25));
                }
            }
            "foxglove.SceneUpdate" => {
                assert_eq!(topic, REFERENCE_PATH_TOPIC, "no scene without a vehicle (set_vehicle)");
                let path = SceneUpdate::decode(data).expect("a SceneUpdate");
                let line = &path.entities[0].lines[0];
                assert_eq!((path.entities[0].frame_id.as_str(), line.r#type), ("world", line_primitive::Type::LineStrip as i32));
                assert_eq!(line.points, [Point3 { x: 1.0, y: 2.0, z: 3.0 }], "the first reference, the path's one point");
                drawn.insert(topic.to_string());
            }
            "foxglove.PosesInFrame" => {
                let trail = PosesInFrame::decode(data).expect("a PosesInFrame");
                assert_eq!((topic, trail.frame_id.as_str(), trail.poses.len()), (TRAIL_TOPIC, "world", 1), "the first truth's pose");
                assert_eq!(trail.poses[0].position.map(|p| p.z), Some(0.25));
                drawn.insert(topic.to_string());
            }
            // Bit for bit, the NaN too (a NaN is not equal to itself: compare the encodings).
            "kestrel.Truth" => assert_eq!(pb::Truth::decode(data).expect("a Truth").encode_to_vec(), data),
            _ => {}
        }
    }
    assert_eq!(drawn, BTreeSet::from([TRAIL_TOPIC.to_string(), REFERENCE_PATH_TOPIC.to_string()]), "the first sample starts both paths");
}

/// The trail keeps a point every [`TRAIL_SPACING`] and the latest after them, sends every
/// [`TRAIL_PERIOD`], and at [`TRAIL_POSES`] thins to every other point with the spacing doubled:
/// over a flight ten times as long as the trail's first span it still starts at the first point,
/// ends at the latest, holds at most `TRAIL_POSES + 1` points, evenly spaced.
#[test]
fn the_trail_spans_the_whole_flight_in_a_bounded_number_of_evenly_spaced_points() {
    let mut trail = Trail::<u64>::new();
    let step = nanoseconds(0.01);
    let (spacing, period) = (nanoseconds(TRAIL_SPACING), nanoseconds(TRAIL_PERIOD));
    let end = 10 * TRAIL_POSES as u64 * spacing;
    let mut sent = Vec::new();
    let mut longest = 0;
    for t in (0..=end).step_by(step as usize) {
        if trail.add(t, t) {
            sent.push(t);
        }
        longest = longest.max(trail.points().len());
        assert_eq!(trail.points().first(), Some(&0), "at {t} ns: the first point stays");
        assert_eq!(trail.points().last(), Some(&t), "at {t} ns: the latest point ends the trail");
    }
    assert_eq!(longest, TRAIL_POSES + 1, "at most TRAIL_POSES kept and the latest");
    assert_eq!(sent, (0..=end).step_by(period as usize).collect::<Vec<_>>(), "a message every TRAIL_PERIOD");
    let kept = &trail.points()[..trail.points().len() - 1];
    let gaps: BTreeSet<u64> = kept.windows(2).map(|pair| pair[1] - pair[0]).collect();
    assert_eq!(gaps.len(), 1, "evenly spaced: {gaps:?}");
    let gap = *gaps.first().expect("a gap");
    assert!(gap > spacing && (gap / spacing).is_power_of_two(), "thinned by halves: {gap} ns");
    assert!(end - kept[kept.len() - 1] < gap, "the last point kept is less than a gap before the latest");
    // A sample written after its tick (older than the last point) changes nothing.
    let before = trail.points().to_vec();
    assert!(!trail.add(end - step, end - step));
    assert_eq!(trail.points(), before);
}
