//! An MCAP writer whose memory does not grow with the file: the flight log's (MCAP 0, the
//! records of the MCAP specification's "Records" section, the same layout as the `mcap` crate's
//! writer gives: schemas and channels in the chunk that first needs them, each chunk followed
//! by its message indexes, metadata and attachments between chunks, and a summary of repeated
//! schemas and channels, statistics, chunk, attachment and metadata indexes and summary
//! offsets).
//!
//! Why not the `mcap` crate's writer: it keeps every chunk's index (times, offsets, one
//! message-index offset per channel) in memory until the summary is written. At one chunk a
//! simulated second that is about 0.6 KB a second, 2 MB an hour, without end — measured on a
//! counting allocator, and seen as the monitor's growth in an hour's soak. This writer
//! sends each chunk's index to an unnamed spill file beside the log as the chunk closes and
//! copies it into the summary at the end, so what it holds is one chunk's records, their
//! compressed form and the channel table. (The crate still reads every log.)
//!
//! Metadata and attachment indexes stay in memory: a flight writes one of each per controller
//! generation and a few at its start.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::Path;

use mcap::records::op;

/// The file's first and last eight bytes.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Opcode and length of a record.
const RECORD_HEADER: u64 = 1 + 8;

/// A channel as the summary repeats it.
struct ChannelRecord {
    schema_id: u16,
    topic: String,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
}

/// A schema as the summary repeats it.
struct SchemaRecord {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

/// The chunk being written: its uncompressed records and what its index and message indexes
/// need. Every buffer is kept and reused for the next chunk.
struct OpenChunk {
    records: Vec<u8>,
    /// Earliest and latest log time of its messages.
    bounds: Option<(u64, u64)>,
    /// Per channel id: the log time and offset (in `records`) of each of its messages.
    message_indexes: Vec<Vec<(u64, u64)>>,
    compressed: Vec<u8>,
    /// The chunk record's fields before its compressed records.
    head: Vec<u8>,
    /// (channel id, offset in the file) of each message index written after it.
    index_offsets: Vec<(u16, u64)>,
    /// Its index record, for the spill file.
    index: Vec<u8>,
}

/// Writes one MCAP file ([`McapWriter::create`] .. [`McapWriter::finish`]).
pub struct McapWriter {
    out: BufWriter<File>,
    /// Bytes written to `out` so far: the next record's offset.
    position: u64,
    /// CRC-32 of every byte before the data end record (the data section's CRC).
    data_crc: crc32fast::Hasher,
    chunk: OpenChunk,
    compressor: zstd::bulk::Compressor<'static>,
    /// Schemas by id - 1 (ids start at 1: 0 means none).
    schemas: Vec<SchemaRecord>,
    /// Channels by id - 1.
    channels: Vec<ChannelRecord>,
    /// Messages per channel id - 1.
    message_counts: Vec<u64>,
    message_bounds: Option<(u64, u64)>,
    chunk_count: u32,
    /// The chunk index records, serialized, in chunk order: copied into the summary.
    chunk_indexes: Option<BufWriter<File>>,
    attachment_indexes: Vec<u8>,
    attachment_count: u32,
    metadata_indexes: Vec<u8>,
    metadata_count: u32,
    /// One record's body, reused.
    scratch: Vec<u8>,
}

impl McapWriter {
    /// Start the file `out` (truncated and empty) with the magic and a header record; the spill
    /// file of chunk indexes is made (unnamed) in `spill_dir`; chunks are zstd at `level`.
    pub fn create(out: File, spill_dir: &Path, profile: &str, library: &str, level: i32) -> io::Result<Self> {
        let spill = tempfile::tempfile_in(spill_dir)?;
        let mut writer = Self {
            out: BufWriter::with_capacity(1 << 16, out),
            position: 0,
            data_crc: crc32fast::Hasher::new(),
            chunk: OpenChunk {
                records: Vec::new(),
                bounds: None,
                message_indexes: Vec::new(),
                compressed: Vec::new(),
                head: Vec::with_capacity(64),
                index_offsets: Vec::new(),
                index: Vec::new(),
            },
            compressor: zstd::bulk::Compressor::new(level)?,
            schemas: Vec::new(),
            channels: Vec::new(),
            message_counts: Vec::new(),
            message_bounds: None,
            chunk_count: 0,
            chunk_indexes: Some(BufWriter::new(spill)),
            attachment_indexes: Vec::new(),
            attachment_count: 0,
            metadata_indexes: Vec::new(),
            metadata_count: 0,
            scratch: Vec::with_capacity(256),
        };
        writer.emit(MAGIC)?;
        writer.scratch.clear();
        put_str(&mut writer.scratch, profile);
        put_str(&mut writer.scratch, library);
        writer.emit_record(op::HEADER)?;
        Ok(writer)
    }

    /// Add a schema (written into the open chunk); its id.
    pub fn add_schema(&mut self, name: &str, encoding: &str, data: &[u8]) -> io::Result<u16> {
        let id = u16::try_from(self.schemas.len() + 1).map_err(|_| too_many("schemas"))?;
        let body = &mut self.scratch;
        body.clear();
        body.extend_from_slice(&id.to_le_bytes());
        put_str(body, name);
        put_str(body, encoding);
        put_u32_len(body, data.len())?;
        body.extend_from_slice(data);
        push_record(&mut self.chunk.records, op::SCHEMA, body);
        self.schemas.push(SchemaRecord { name: name.into(), encoding: encoding.into(), data: data.to_vec() });
        Ok(id)
    }

    /// Add a channel of schema `schema_id` (written into the open chunk); its id.
    pub fn add_channel(
        &mut self,
        schema_id: u16,
        topic: &str,
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> io::Result<u16> {
        let id = u16::try_from(self.channels.len() + 1).map_err(|_| too_many("channels"))?;
        let channel =
            ChannelRecord { schema_id, topic: topic.into(), message_encoding: message_encoding.into(), metadata: metadata.clone() };
        self.scratch.clear();
        put_channel(&mut self.scratch, id, &channel)?;
        push_record(&mut self.chunk.records, op::CHANNEL, &self.scratch);
        self.channels.push(channel);
        self.message_counts.push(0);
        self.chunk.message_indexes.push(Vec::new());
        Ok(id)
    }

    /// A message on channel `channel_id` into the open chunk.
    pub fn write_message(&mut self, channel_id: u16, sequence: u32, log_time: u64, publish_time: u64, data: &[u8]) -> io::Result<()> {
        let slot = usize::from(channel_id).checked_sub(1).filter(|&i| i < self.channels.len());
        let Some(slot) = slot else {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, format!("no channel {channel_id}")));
        };
        let records = &mut self.chunk.records;
        self.chunk.message_indexes[slot].push((log_time, records.len() as u64));
        records.push(op::MESSAGE);
        records.extend_from_slice(&(2 + 4 + 8 + 8 + data.len() as u64).to_le_bytes());
        records.extend_from_slice(&channel_id.to_le_bytes());
        records.extend_from_slice(&sequence.to_le_bytes());
        records.extend_from_slice(&log_time.to_le_bytes());
        records.extend_from_slice(&publish_time.to_le_bytes());
        records.extend_from_slice(data);
        self.message_counts[slot] += 1;
        for bounds in [&mut self.chunk.bounds, &mut self.message_bounds] {
            *bounds = Some(bounds.map_or((log_time, log_time), |(start, end)| (start.min(log_time), end.max(log_time))));
        }
        Ok(())
    }

    /// Close the open chunk, if it holds anything: compress it, write it and its message
    /// indexes, spill its index; then hand everything written to the file (not yet synced).
    pub fn close_chunk(&mut self) -> io::Result<()> {
        self.end_chunk()?;
        self.out.flush()
    }

    fn end_chunk(&mut self) -> io::Result<()> {
        if self.chunk.records.is_empty() {
            return Ok(());
        }
        let chunk_start = self.position;
        let (start, end) = self.chunk.bounds.take().unwrap_or((0, 0));
        let uncompressed = &self.chunk.records;
        let compressed = &mut self.chunk.compressed;
        compressed.clear();
        compressed.reserve(zstd::zstd_safe::compress_bound(uncompressed.len()));
        self.compressor.compress_to_buffer(uncompressed.as_slice(), compressed)?;
        let head = &mut self.chunk.head;
        head.clear();
        head.extend_from_slice(&start.to_le_bytes());
        head.extend_from_slice(&end.to_le_bytes());
        head.extend_from_slice(&(uncompressed.len() as u64).to_le_bytes());
        head.extend_from_slice(&crc32fast::hash(uncompressed).to_le_bytes());
        put_str(head, "zstd");
        head.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        let chunk_length = RECORD_HEADER + head.len() as u64 + compressed.len() as u64;
        let compressed_len = compressed.len() as u64;
        let uncompressed_len = uncompressed.len() as u64;
        let mut record_header = [0u8; RECORD_HEADER as usize];
        record_header[0] = op::CHUNK;
        record_header[1..].copy_from_slice(&(chunk_length - RECORD_HEADER).to_le_bytes());
        self.emit(&record_header)?;
        let head = std::mem::take(&mut self.chunk.head);
        let written = self.emit(&head);
        self.chunk.head = head;
        written?;
        let compressed = std::mem::take(&mut self.chunk.compressed);
        let written = self.emit(&compressed);
        self.chunk.compressed = compressed;
        written?;
        // The message indexes, by channel id, of the channels with messages in the chunk.
        let indexes_start = self.position;
        self.chunk.index_offsets.clear();
        for slot in 0..self.chunk.message_indexes.len() {
            if self.chunk.message_indexes[slot].is_empty() {
                continue;
            }
            let channel_id = (slot + 1) as u16;
            self.chunk.index_offsets.push((channel_id, self.position));
            let body = &mut self.scratch;
            body.clear();
            body.extend_from_slice(&channel_id.to_le_bytes());
            put_u32_len(body, self.chunk.message_indexes[slot].len() * 16)?;
            for (log_time, offset) in self.chunk.message_indexes[slot].drain(..) {
                body.extend_from_slice(&log_time.to_le_bytes());
                body.extend_from_slice(&offset.to_le_bytes());
            }
            self.emit_record(op::MESSAGE_INDEX)?;
        }
        let message_index_length = self.position - indexes_start;
        self.chunk.records.clear();
        self.chunk_count += 1;
        // The chunk's index, to the spill file.
        let body = &mut self.scratch;
        body.clear();
        for value in [start, end, chunk_start, chunk_length] {
            body.extend_from_slice(&value.to_le_bytes());
        }
        put_u32_len(body, self.chunk.index_offsets.len() * 10)?;
        for &(channel_id, offset) in &self.chunk.index_offsets {
            body.extend_from_slice(&channel_id.to_le_bytes());
            body.extend_from_slice(&offset.to_le_bytes());
        }
        body.extend_from_slice(&message_index_length.to_le_bytes());
        put_str(body, "zstd");
        body.extend_from_slice(&compressed_len.to_le_bytes());
        body.extend_from_slice(&uncompressed_len.to_le_bytes());
        let index = &mut self.chunk.index;
        index.clear();
        push_record(index, op::CHUNK_INDEX, body);
        match &mut self.chunk_indexes {
            Some(spill) => spill.write_all(index),
            None => Err(io::Error::other("the writer has finished")),
        }
    }

    /// An attachment record, between chunks (the open one is closed first).
    pub fn attach(&mut self, log_time: u64, create_time: u64, name: &str, media_type: &str, data: &[u8]) -> io::Result<()> {
        self.end_chunk()?;
        let offset = self.position;
        let body = &mut self.scratch;
        body.clear();
        body.extend_from_slice(&log_time.to_le_bytes());
        body.extend_from_slice(&create_time.to_le_bytes());
        put_str(body, name);
        put_str(body, media_type);
        body.extend_from_slice(&(data.len() as u64).to_le_bytes());
        body.extend_from_slice(data);
        // The attachment's CRC covers every field before it.
        let crc = crc32fast::hash(body);
        body.extend_from_slice(&crc.to_le_bytes());
        self.emit_record(op::ATTACHMENT)?;
        let index = &mut self.attachment_indexes;
        let mut body = Vec::new();
        for value in [offset, self.position - offset, log_time, create_time, data.len() as u64] {
            body.extend_from_slice(&value.to_le_bytes());
        }
        put_str(&mut body, name);
        put_str(&mut body, media_type);
        push_record(index, op::ATTACHMENT_INDEX, &body);
        self.attachment_count += 1;
        Ok(())
    }

    /// A metadata record, between chunks (the open one is closed first).
    pub fn write_metadata(&mut self, name: &str, entries: &BTreeMap<String, String>) -> io::Result<()> {
        self.end_chunk()?;
        let offset = self.position;
        self.scratch.clear();
        put_str(&mut self.scratch, name);
        put_string_map(&mut self.scratch, entries)?;
        self.emit_record(op::METADATA)?;
        let mut body = Vec::new();
        body.extend_from_slice(&offset.to_le_bytes());
        body.extend_from_slice(&(self.position - offset).to_le_bytes());
        put_str(&mut body, name);
        push_record(&mut self.metadata_indexes, op::METADATA_INDEX, &body);
        self.metadata_count += 1;
        Ok(())
    }

    /// Close the open chunk, write the data end record, the summary, the footer and the closing
    /// magic; the file, flushed (not synced).
    pub fn finish(mut self) -> io::Result<File> {
        self.end_chunk()?;
        self.scratch.clear();
        self.scratch.extend_from_slice(&self.data_crc.clone().finalize().to_le_bytes());
        self.emit_record(op::DATA_END)?;
        let summary_start = self.position;
        // From here, `data_crc` is the summary's CRC.
        self.data_crc = crc32fast::Hasher::new();
        let mut groups: Vec<(u8, u64, u64)> = Vec::new();
        let mut group = |writer: &mut Self, opcode: u8, start: u64| {
            if writer.position > start {
                groups.push((opcode, start, writer.position - start));
            }
        };
        let start = self.position;
        for id in 1..=self.schemas.len() {
            let schema = &self.schemas[id - 1];
            let mut body = Vec::new();
            body.extend_from_slice(&(id as u16).to_le_bytes());
            put_str(&mut body, &schema.name);
            put_str(&mut body, &schema.encoding);
            put_u32_len(&mut body, schema.data.len())?;
            body.extend_from_slice(&schema.data);
            self.scratch = body;
            self.emit_record(op::SCHEMA)?;
        }
        group(&mut self, op::SCHEMA, start);
        let start = self.position;
        for id in 1..=self.channels.len() {
            let mut body = Vec::new();
            put_channel(&mut body, id as u16, &self.channels[id - 1])?;
            self.scratch = body;
            self.emit_record(op::CHANNEL)?;
        }
        group(&mut self, op::CHANNEL, start);
        let start = self.position;
        let (message_start, message_end) = self.message_bounds.unwrap_or((0, 0));
        let mut body = Vec::new();
        body.extend_from_slice(&self.message_counts.iter().sum::<u64>().to_le_bytes());
        body.extend_from_slice(&(self.schemas.len() as u16).to_le_bytes());
        body.extend_from_slice(&(self.channels.len() as u32).to_le_bytes());
        body.extend_from_slice(&self.attachment_count.to_le_bytes());
        body.extend_from_slice(&self.metadata_count.to_le_bytes());
        body.extend_from_slice(&self.chunk_count.to_le_bytes());
        body.extend_from_slice(&message_start.to_le_bytes());
        body.extend_from_slice(&message_end.to_le_bytes());
        let counted: Vec<(u16, u64)> =
            self.message_counts.iter().enumerate().filter(|(_, &n)| n > 0).map(|(i, &n)| ((i + 1) as u16, n)).collect();
        put_u32_len(&mut body, counted.len() * 10)?;
        for (channel_id, count) in counted {
            body.extend_from_slice(&channel_id.to_le_bytes());
            body.extend_from_slice(&count.to_le_bytes());
        }
        self.scratch = body;
        self.emit_record(op::STATISTICS)?;
        group(&mut self, op::STATISTICS, start);
        let start = self.position;
        let spill = self.chunk_indexes.take().expect("finish runs once");
        let mut spill = spill.into_inner().map_err(|e| e.into_error())?;
        spill.seek(SeekFrom::Start(0))?;
        let mut buffer = vec![0u8; 1 << 16];
        loop {
            let n = spill.read(&mut buffer)?;
            if n == 0 {
                break;
            }
            self.emit(&buffer[..n])?;
        }
        group(&mut self, op::CHUNK_INDEX, start);
        let start = self.position;
        let attachment_indexes = std::mem::take(&mut self.attachment_indexes);
        self.emit(&attachment_indexes)?;
        group(&mut self, op::ATTACHMENT_INDEX, start);
        let start = self.position;
        let metadata_indexes = std::mem::take(&mut self.metadata_indexes);
        self.emit(&metadata_indexes)?;
        group(&mut self, op::METADATA_INDEX, start);
        let summary_offset_start = self.position;
        for (opcode, start, length) in groups {
            self.scratch.clear();
            self.scratch.push(opcode);
            self.scratch.extend_from_slice(&start.to_le_bytes());
            self.scratch.extend_from_slice(&length.to_le_bytes());
            self.emit_record(op::SUMMARY_OFFSET)?;
        }
        // The footer; the summary's CRC covers the footer's fields before it.
        let mut footer = Vec::with_capacity(RECORD_HEADER as usize + 20);
        footer.push(op::FOOTER);
        footer.extend_from_slice(&20u64.to_le_bytes());
        footer.extend_from_slice(&summary_start.to_le_bytes());
        footer.extend_from_slice(&summary_offset_start.to_le_bytes());
        self.emit(&footer)?;
        let summary_crc = self.data_crc.clone().finalize();
        self.emit(&summary_crc.to_le_bytes())?;
        self.emit(MAGIC)?;
        self.out.flush()?;
        self.out.into_inner().map_err(|e| e.into_error())
    }

    /// Write `bytes` to the file, counting and hashing them.
    fn emit(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.out.write_all(bytes)?;
        self.data_crc.update(bytes);
        self.position += bytes.len() as u64;
        Ok(())
    }

    /// Write a record of `opcode` whose body is `scratch`.
    fn emit_record(&mut self, opcode: u8) -> io::Result<()> {
        let mut header = [0u8; RECORD_HEADER as usize];
        header[0] = opcode;
        header[1..].copy_from_slice(&(self.scratch.len() as u64).to_le_bytes());
        self.emit(&header)?;
        let body = std::mem::take(&mut self.scratch);
        let written = self.emit(&body);
        self.scratch = body;
        written
    }
}

fn too_many(what: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, format!("more {what} than an MCAP file numbers (65,535)"))
}

/// Append a record of `opcode` and `body` to `into`.
fn push_record(into: &mut Vec<u8>, opcode: u8, body: &[u8]) {
    into.push(opcode);
    into.extend_from_slice(&(body.len() as u64).to_le_bytes());
    into.extend_from_slice(body);
}

/// An MCAP string: its length (u32) and its UTF-8 bytes.
fn put_str(into: &mut Vec<u8>, s: &str) {
    into.extend_from_slice(&(s.len() as u32).to_le_bytes());
    into.extend_from_slice(s.as_bytes());
}

/// A length prefix of 32 bits.
fn put_u32_len(into: &mut Vec<u8>, length: usize) -> io::Result<()> {
    let length = u32::try_from(length).map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "a field longer than 4 GiB"))?;
    into.extend_from_slice(&length.to_le_bytes());
    Ok(())
}

/// A map of strings: its length in bytes, then each key and value.
fn put_string_map(into: &mut Vec<u8>, map: &BTreeMap<String, String>) -> io::Result<()> {
    put_u32_len(into, map.iter().map(|(k, v)| 8 + k.len() + v.len()).sum())?;
    for (key, value) in map {
        put_str(into, key);
        put_str(into, value);
    }
    Ok(())
}

fn put_channel(into: &mut Vec<u8>, id: u16, channel: &ChannelRecord) -> io::Result<()> {
    into.extend_from_slice(&id.to_le_bytes());
    into.extend_from_slice(&channel.schema_id.to_le_bytes());
    put_str(into, &channel.topic);
    put_str(into, &channel.message_encoding);
    put_string_map(into, &channel.metadata)
}
