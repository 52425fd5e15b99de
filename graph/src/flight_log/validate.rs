//! The check of every byte of a flight log as it is read: the file's structure walked record by
//! record, each chunk inflated and checked, and every index and the summary set against what
//! they index. Damage is refused naming the file and the byte offset.

use super::*;

/// The facts of a schema as the data section declared it: name, encoding, data.
pub(super) type SchemaFacts = (String, String, Vec<u8>);

/// Where the file-level walk is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Section {
    /// Before the header record.
    Start,
    /// The data section, after the header.
    Data,
    /// After the data end record.
    Summary,
}

/// The order of the summary's groups as Kestrel's writer writes them.
pub(super) fn summary_rank(opcode: u8) -> Option<u8> {
    match opcode {
        op::SCHEMA => Some(0),
        op::CHANNEL => Some(1),
        op::STATISTICS => Some(2),
        op::CHUNK_INDEX => Some(3),
        op::ATTACHMENT_INDEX => Some(4),
        op::METADATA_INDEX => Some(5),
        op::SUMMARY_OFFSET => Some(6),
        _ => None,
    }
}

/// The message indexes a chunk just read still owes: per channel, the log time and offset of
/// each of its messages, as the chunk holds them.
pub(super) struct Owed {
    chunk: usize,
    expected: BTreeMap<u16, Vec<mcap::records::MessageIndexEntry>>,
    last_channel: Option<u16>,
}

/// The bytes a walk reads: a file, read record by record (what a reader of any length holds at
/// once is one record, a chunk at most), or a log already in memory.
#[derive(Clone, Copy)]
pub(super) enum Bytes<'a> {
    Memory(&'a [u8]),
    File { file: &'a File, len: usize },
}

impl Bytes<'_> {
    pub(super) fn len(&self) -> usize {
        match self {
            Bytes::Memory(bytes) => bytes.len(),
            Bytes::File { len, .. } => *len,
        }
    }

    /// Fill `buf` from byte `at`.
    pub(super) fn read_at(&self, at: usize, buf: &mut [u8]) -> std::io::Result<()> {
        match self {
            Bytes::Memory(bytes) => {
                buf.copy_from_slice(&bytes[at..at + buf.len()]);
                Ok(())
            }
            Bytes::File { file, .. } => std::os::unix::fs::FileExt::read_exact_at(*file, buf, at as u64),
        }
    }
}

/// The state of one walk over a log.
pub(super) struct Reading<'a> {
    path: &'a Path,
    bytes: Bytes<'a>,
    /// The record being taken, its header included (one buffer, reused).
    record: Vec<u8>,
    /// The file ends with MCAP's closing magic bytes: its writer finished it, so a record that
    /// runs past the end is damage, not a cut.
    finished: bool,
    reader: mcap::sans_io::LinearReader,
    /// Bytes handed to the reader.
    fed: usize,
    section: Section,
    decoder: Decoder,
    /// What each chunk read is, as its chunk index must say.
    chunks: Vec<mcap::records::ChunkIndex>,
    /// Where each chunk is, and the least tick of its messages, for a reader that streams them.
    spans: Vec<ChunkSpan>,
    owed: Option<Owed>,
    message_bounds: Option<(u64, u64)>,
    /// Where the data section ends (and the summary starts).
    data_end: usize,
    /// The summary's groups read so far, as (opcode, start, length): what its summary offsets
    /// must say.
    groups: Vec<(u8, u64, u64)>,
    summary_schemas: BTreeSet<u16>,
    summary_channels: BTreeSet<u16>,
    statistics: bool,
    chunk_indexes: usize,
    summary_offsets: usize,
    summary_offset_start: Option<usize>,
    /// The metadata records of the data section, as the summary's metadata indexes must list them.
    metadata_indexes: Vec<mcap::records::MetadataIndex>,
    /// The summary's metadata indexes read so far.
    summary_metadata_indexes: usize,
    /// The attachments of the data section, as the summary's attachment indexes must list them.
    attachment_indexes: Vec<mcap::records::AttachmentIndex>,
    summary_attachment_indexes: usize,
}

impl<'a> Reading<'a> {
    /// A walk over `bytes` that keeps every message (`keep_ticks`), or only what is small
    /// (the events, the metadata, the attachments) and what ticks each topic holds.
    pub(super) fn new(path: &'a Path, bytes: Bytes<'a>, keep_ticks: bool) -> Self {
        let options = mcap::sans_io::LinearReaderOptions::default()
            .with_emit_chunks(true)
            .with_validate_data_section_crc(true)
            .with_validate_summary_section_crc(true)
            .with_check_finishes_after_end_magic(true)
            .with_record_length_limit(bytes.len());
        Self {
            path,
            bytes,
            record: Vec::new(),
            finished: false,
            reader: mcap::sans_io::LinearReader::new_with_options(options),
            fed: 0,
            section: Section::Start,
            decoder: Decoder::new(keep_ticks),
            chunks: Vec::new(),
            spans: Vec::new(),
            owed: None,
            message_bounds: None,
            data_end: 0,
            groups: Vec::new(),
            summary_schemas: BTreeSet::new(),
            summary_channels: BTreeSet::new(),
            statistics: false,
            chunk_indexes: 0,
            summary_offsets: 0,
            summary_offset_start: None,
            metadata_indexes: Vec::new(),
            summary_metadata_indexes: 0,
            attachment_indexes: Vec::new(),
            summary_attachment_indexes: 0,
        }
    }

    pub(super) fn damaged(&self, offset: usize, problem: String) -> FlightLogError {
        FlightLogError::Damaged { path: self.path.display().to_string(), offset: offset as u64, problem }
    }

    /// Fill `buf` from byte `at` of the file.
    fn read_at(&self, at: usize, buf: &mut [u8]) -> Result<(), FlightLogError> {
        self.bytes.read_at(at, buf).map_err(|source| FlightLogError::Open { path: self.path.display().to_string(), source })
    }

    /// Every byte from `at` to the end of the file is zero.
    fn zeros_from(&self, at: usize) -> Result<bool, FlightLogError> {
        let mut block = vec![0u8; 64 << 10];
        let mut offset = at;
        while offset < self.bytes.len() {
            let n = block.len().min(self.bytes.len() - offset);
            self.read_at(offset, &mut block[..n])?;
            if block[..n].iter().any(|b| *b != 0) {
                return Ok(false);
            }
            offset += n;
        }
        Ok(true)
    }

    /// The reader's next record (opcode and length), feeding it the file as it asks.
    fn next_record(&mut self) -> Option<Result<(u8, usize), mcap::McapError>> {
        loop {
            match self.reader.next_event()? {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.bytes.len() - self.fed);
                    if let Err(e) = self.bytes.read_at(self.fed, self.reader.insert(n)) {
                        return Some(Err(mcap::McapError::Io(e)));
                    }
                    self.reader.notify_read(n);
                    self.fed += n;
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => return Some(Ok((opcode, data.len()))),
                Err(e) => return Some(Err(e)),
            }
        }
    }

    /// The file ends at `at`, before a whole file's end (`what` says how): a partial log when
    /// the writer did not finish it (`why` says where it stopped), damage when it did.
    fn ran_out(mut self, at: usize, why: String, what: String) -> Result<Walked, FlightLogError> {
        if self.finished {
            return Err(self.damaged(
                at,
                format!("{what}; the file ends with the closing magic bytes, as only a finished log does: damaged, not cut short"),
            ));
        }
        // A cut may leave the chunk before it owing some of its message indexes: what it holds
        // is whole (its CRC was checked), so it counts.
        self.owed = None;
        let into = &self.decoder.into;
        let last = &self.decoder.coverage.last;
        let last_tick = if into.topics.iter().any(|t| t == TOPICS[LEDGER_TOPIC]) {
            last[LEDGER_TOPIC]
        } else {
            // Without a ledger, the last tick of which every declared topic has its message.
            TOPICS[..LEDGER_TOPIC]
                .iter()
                .zip(last)
                .filter(|(topic, _)| into.topics.iter().any(|t| t == *topic))
                .map(|(_, tick)| *tick)
                .min()
                .flatten()
        };
        self.decoder.into.keep_up_to(last_tick);
        self.decoder.coverage.keep_up_to(last_tick);
        self.decoder.into.partial = Some(Partial { last_tick, offset: at as u64, why });
        self.count_topics();
        Ok(self.finish())
    }

    /// What the walk read: the record, and where its chunks are.
    fn finish(self) -> Walked {
        let mut record = self.decoder.into;
        record.coverage = self.decoder.coverage;
        Walked { record, spans: self.spans }
    }

    /// Every declared channel's topic with the messages the file holds on it (0 for a
    /// channel without any), for a reader to tell what the file holds as it is, restored or not.
    fn count_topics(&mut self) {
        let decoder = &mut self.decoder;
        for (id, channel) in &decoder.channels {
            *decoder.into.messages_per_topic.entry(channel.topic.clone()).or_insert(0) +=
                decoder.message_counts.get(id).copied().unwrap_or(0);
        }
    }

    /// Why a file ends inside the record at `at` (of kind `opcode`, `length` bytes long).
    fn cut_inside(&self, opcode: u8, length: u64) -> String {
        match (self.section, opcode) {
            (Section::Start, _) => "cut inside the header record: the log holds nothing".into(),
            (Section::Data, op::CHUNK) if length == u64::MAX => {
                "the writer did not finish (the log ends inside a chunk it never closed)".into()
            }
            (Section::Data, op::CHUNK) => "cut inside a chunk".into(),
            (Section::Data, op::MESSAGE_INDEX) => "cut inside the message indexes after a chunk".into(),
            (Section::Data, op::DATA_END) => "cut inside the data end record (the data section is whole, but its CRC is lost)".into(),
            (Section::Data, _) => "cut inside a record of the data section".into(),
            (Section::Summary, op::FOOTER) => "cut inside the footer (the data section is whole, its CRC checked)".into(),
            (Section::Summary, _) => "cut inside the summary (the data section is whole, its CRC checked)".into(),
        }
    }

    /// Walk the whole file: what it holds, or where it is damaged.
    pub(super) fn walk(mut self) -> Result<Walked, FlightLogError> {
        let len = self.bytes.len();
        let mut magic = [0u8; MAGIC.len()];
        if len < MAGIC.len() || self.read_at(0, &mut magic).is_err() || magic != *MAGIC {
            return Err(self.damaged(0, "it does not start with the MCAP magic bytes: not an MCAP file (or empty)".into()));
        }
        if len > MAGIC.len() {
            self.read_at(len - MAGIC.len(), &mut magic)?;
            self.finished = magic == *MAGIC;
        }
        let mut offset = MAGIC.len();
        let mut header = [0u8; RECORD_HEADER];
        loop {
            let left = self.bytes.len() - offset;
            if left > 0 {
                self.read_at(offset, &mut header[..1])?;
            }
            // A file system's unwritten blocks after a power cut read as zeros; MCAP has no
            // record of kind 0.
            if left > 0 && header[0] == 0 && self.zeros_from(offset)? {
                let why = format!("the writer did not finish (the log ends in {left} zero bytes, blocks never written)");
                return self.ran_out(offset, why, format!("{left} zero bytes where a record starts"));
            }
            if left == 0 {
                let why = match self.section {
                    Section::Start => "the writer did not finish (the log holds only the magic bytes)".to_string(),
                    Section::Data => "the writer did not finish (the log ends inside the data section)".to_string(),
                    Section::Summary => "cut inside the summary (the data section is whole, its CRC checked)".to_string(),
                };
                return self.ran_out(offset, why, "the file ends before its footer".into());
            }
            if left < RECORD_HEADER {
                let why = format!("cut inside a record's header: {left} of its 9 bytes are in the file");
                return self.ran_out(offset, why, format!("only {left} bytes left where a record header takes 9"));
            }
            self.read_at(offset, &mut header)?;
            let opcode = header[0];
            let length = u64::from_le_bytes(header[1..].try_into().expect("8 bytes"));
            let available = (left - RECORD_HEADER) as u64;
            if length > available {
                let mut why = self.cut_inside(opcode, length);
                if length != u64::MAX {
                    why += &format!(": {available} of its {length} bytes are in the file");
                }
                let what = format!("a record of kind {opcode:#04x} says it is {length} bytes long but only {available} follow");
                return self.ran_out(offset, why, what);
            }
            let length = length as usize;
            // The records whose kind no Kestrel log has are refused before the reader sees them.
            self.expect_kind(offset, opcode)?;
            if length as u64 > MAX_CHUNK {
                return Err(self.damaged(offset, format!("a record of kind {opcode:#04x} says it is {length} bytes long, more than any record of a Kestrel flight log ({MAX_CHUNK} bytes)")));
            }
            match self.next_record() {
                Some(Ok((o, l))) if o == opcode && l == length => {}
                Some(Ok((o, l))) => {
                    return Err(self.damaged(offset, format!("the reader found a record of kind {o:#04x}, {l} bytes long, where one of kind {opcode:#04x}, {length} bytes long, starts")))
                }
                Some(Err(e)) => return Err(self.damaged(offset, explain(opcode, offset, e))),
                None => return Err(self.damaged(offset, "the reader found no record where one starts".into())),
            }
            let mut record = std::mem::take(&mut self.record);
            record.resize(RECORD_HEADER + length, 0);
            self.read_at(offset, &mut record)?;
            let end = offset + RECORD_HEADER + length;
            let taken = self.take_record(offset, opcode, &record);
            self.record = record;
            taken?;
            offset = end;
            if opcode == op::FOOTER {
                break;
            }
        }
        // The closing magic bytes, and nothing after them.
        let left = self.bytes.len() - offset;
        let mut tail = [0u8; MAGIC.len()];
        if left < MAGIC.len() && self.read_at(offset, &mut tail[..left]).is_ok() && MAGIC.starts_with(&tail[..left]) {
            let why = format!(
                "cut inside the closing magic bytes, {left} of 8 in the file (the data section and the summary are whole, their CRCs checked)"
            );
            return self.ran_out(offset, why, format!("only {left} of the 8 closing magic bytes"));
        }
        match self.next_record() {
            None => {
                self.count_topics();
                Ok(self.finish())
            }
            Some(Ok((opcode, _))) => {
                Err(self.damaged(offset + MAGIC.len(), format!("a record of kind {opcode:#04x} after the closing magic bytes")))
            }
            Some(Err(mcap::McapError::BytesAfterEndMagic)) => Err(self.damaged(
                offset + MAGIC.len(),
                format!(
                    "{} bytes follow the closing magic bytes (a log written twice, or appended to)",
                    self.bytes.len() - offset - MAGIC.len()
                ),
            )),
            Some(Err(e)) => Err(self.damaged(offset, format!("where the closing magic bytes belong: {e}"))),
        }
    }

    /// Refuse a record of a kind a Kestrel log never holds where it stands.
    fn expect_kind(&self, offset: usize, opcode: u8) -> Result<(), FlightLogError> {
        let allowed = match self.section {
            Section::Start => opcode == op::HEADER,
            Section::Data => matches!(opcode, op::CHUNK | op::MESSAGE_INDEX | op::METADATA | op::ATTACHMENT | op::DATA_END),
            Section::Summary => summary_rank(opcode).is_some() || opcode == op::FOOTER,
        };
        if allowed {
            return Ok(());
        }
        let where_ = match self.section {
            Section::Start => "where the header record belongs",
            Section::Data => "in the data section",
            Section::Summary => "in the summary",
        };
        Err(self.damaged(offset, format!("a record of kind {opcode:#04x} {where_}, which a Kestrel flight log never has there")))
    }

    /// Check one record of the file and take what it holds.
    fn take_record(&mut self, offset: usize, opcode: u8, record: &[u8]) -> Result<(), FlightLogError> {
        let body = &record[RECORD_HEADER..];
        let parsed = mcap::parse_record(opcode, body)
            .map_err(|e| self.damaged(offset, format!("a record of kind {opcode:#04x} cannot be parsed: {e}")))?;
        if opcode != op::MESSAGE_INDEX {
            self.settle_owed(offset)?;
        }
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, problem));
        match parsed {
            Record::Header(_) => self.section = Section::Data,
            Record::Chunk { header, data } => {
                let records = self.chunk(offset, &header, data.len(), record)?;
                self.chunks.push(records);
            }
            Record::MessageIndex(index) => self.message_index(offset, body.len(), index)?,
            Record::Metadata(metadata) => {
                if self.decoder.into.metadata.contains_key(&metadata.name) {
                    return fail(self, format!("a second metadata record named {:?}", metadata.name));
                }
                self.metadata_indexes.push(mcap::records::MetadataIndex {
                    offset: offset as u64,
                    length: (RECORD_HEADER + body.len()) as u64,
                    name: metadata.name.clone(),
                });
                self.decoder.into.metadata.insert(metadata.name, metadata.metadata);
            }
            Record::Attachment { header, data, crc } => self.attachment(offset, body, header, data, crc)?,
            Record::AttachmentIndex(index) => {
                let (records, read) = (&self.attachment_indexes, &mut self.summary_attachment_indexes);
                if let Err(problem) = next_summary_index(records, read, index, ("attachment index", "attachments", "its attachment")) {
                    return fail(self, problem);
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::MetadataIndex(index) => {
                let (records, read) = (&self.metadata_indexes, &mut self.summary_metadata_indexes);
                if let Err(problem) = next_summary_index(records, read, index, ("metadata index", "metadata records", "its record")) {
                    return fail(self, problem);
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::DataEnd(end) => {
                if body.len() != 4 {
                    return fail(self, format!("the data end record is {} bytes long where it takes 4", body.len()));
                }
                if end.data_section_crc == 0 {
                    return fail(self, "the data end record has no CRC (a Kestrel flight log always has one)".into());
                }
                self.section = Section::Summary;
                self.data_end = offset + RECORD_HEADER + body.len();
            }
            Record::Schema { header, data } => {
                let known = self.decoder.schemas.get(&header.id);
                if known != Some(&(header.name.clone(), header.encoding.clone(), data.to_vec())) {
                    return fail(self, format!("the summary's schema {} ({:?}) is not the data section's", header.id, header.name));
                }
                if !self.summary_schemas.insert(header.id) {
                    return fail(self, format!("the summary repeats schema {} twice", header.id));
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::Channel(channel) => {
                if self.decoder.channels.get(&channel.id) != Some(&channel) {
                    return fail(self, format!("the summary's channel {} ({:?}) is not the data section's", channel.id, channel.topic));
                }
                if !self.summary_channels.insert(channel.id) {
                    return fail(self, format!("the summary repeats channel {} twice", channel.id));
                }
                self.group(offset, opcode, body.len())?;
            }
            Record::Statistics(statistics) => self.statistics(offset, opcode, body.len(), statistics)?,
            Record::ChunkIndex(index) => {
                let Some(chunk) = self.chunks.get(self.chunk_indexes) else {
                    return fail(self, format!("chunk index {} of only {} chunks", self.chunk_indexes + 1, self.chunks.len()));
                };
                if index != *chunk {
                    return fail(
                        self,
                        format!(
                            "chunk index {} does not describe the chunk at byte offset {}: {index:?} against {chunk:?}",
                            self.chunk_indexes + 1,
                            chunk.chunk_start_offset
                        ),
                    );
                }
                self.chunk_indexes += 1;
                self.group(offset, opcode, body.len())?;
            }
            Record::SummaryOffset(summary_offset) => {
                self.summary_offset_start.get_or_insert(offset);
                let Some(&(group_opcode, group_start, group_length)) = self.groups.get(self.summary_offsets) else {
                    return fail(self, format!("summary offset {} of only {} groups", self.summary_offsets + 1, self.groups.len()));
                };
                let expected = mcap::records::SummaryOffset { group_opcode, group_start, group_length };
                if summary_offset != expected {
                    return fail(self, format!("a summary offset does not point at its group: {summary_offset:?} against {expected:?}"));
                }
                self.summary_offsets += 1;
            }
            Record::Footer(footer) => self.footer(offset, body.len(), footer)?,
            _ => return fail(self, format!("a record of kind {opcode:#04x}, which a Kestrel flight log never has")),
        }
        Ok(())
    }

    /// A message index: it must follow a chunk, in channel order, and list exactly that chunk's messages of its channel.
    fn message_index(&mut self, offset: usize, body_len: usize, index: mcap::records::MessageIndex) -> Result<(), FlightLogError> {
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, problem));
        let Some(owed) = &mut self.owed else {
            return fail(self, format!("a message index (channel {}) that follows no chunk", index.channel_id));
        };
        if owed.last_channel.is_some_and(|c| c >= index.channel_id) {
            return fail(self, format!("a message index of channel {} out of order", index.channel_id));
        }
        owed.last_channel = Some(index.channel_id);
        let chunk = owed.chunk;
        match owed.expected.remove(&index.channel_id) {
            Some(expected) if expected == index.records => {}
            Some(expected) => {
                return fail(
                    self,
                    format!(
                        "the message index of channel {} does not list the messages of the chunk at byte offset {} ({} entries against {} messages, or other times or offsets)",
                        index.channel_id,
                        self.chunks[chunk].chunk_start_offset,
                        index.records.len(),
                        expected.len()
                    ),
                )
            }
            None => {
                return fail(
                    self,
                    format!(
                        "a message index of channel {}, which has no message in the chunk at byte offset {}",
                        index.channel_id, self.chunks[chunk].chunk_start_offset
                    ),
                )
            }
        }
        let facts = &mut self.chunks[chunk];
        facts.message_index_offsets.insert(index.channel_id, offset as u64);
        facts.message_index_length += (RECORD_HEADER + body_len) as u64;
        Ok(())
    }

    /// An attachment: its CRC present and right, its name not seen before.
    fn attachment(
        &mut self,
        offset: usize,
        body: &[u8],
        header: mcap::records::AttachmentHeader,
        data: std::borrow::Cow<'_, [u8]>,
        crc: u32,
    ) -> Result<(), FlightLogError> {
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, problem));
        if crc == 0 {
            return fail(self, format!("the attachment {:?} has no CRC (a Kestrel flight log always has one)", header.name));
        }
        if crc32fast::hash(&body[..body.len() - 4]) != crc {
            return fail(self, format!("the attachment {:?} does not match its CRC", header.name));
        }
        if self.decoder.into.attachments.contains_key(&header.name) {
            return fail(self, format!("a second attachment named {:?}", header.name));
        }
        self.attachment_indexes.push(mcap::records::AttachmentIndex {
            offset: offset as u64,
            length: (RECORD_HEADER + body.len()) as u64,
            log_time: header.log_time,
            create_time: header.create_time,
            data_size: data.len() as u64,
            name: header.name.clone(),
            media_type: header.media_type.clone(),
        });
        self.decoder.into.attachments.insert(header.name, (header.media_type, data.into_owned()));
        Ok(())
    }

    /// The statistics: once, counting exactly what the data section holds.
    fn statistics(
        &mut self,
        offset: usize,
        opcode: u8,
        body_len: usize,
        statistics: mcap::records::Statistics,
    ) -> Result<(), FlightLogError> {
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, problem));
        let (start, end) = self.message_bounds.unwrap_or((0, 0));
        let expected = mcap::records::Statistics {
            message_count: self.decoder.message_counts.values().sum(),
            schema_count: self.decoder.schemas.len() as u16,
            channel_count: self.decoder.channels.len() as u32,
            attachment_count: self.attachment_indexes.len() as u32,
            metadata_count: self.metadata_indexes.len() as u32,
            chunk_count: self.chunks.len() as u32,
            message_start_time: start,
            message_end_time: end,
            channel_message_counts: self.decoder.message_counts.clone(),
        };
        if self.statistics {
            return fail(self, "a second statistics record".into());
        }
        if statistics != expected {
            return fail(self, format!("the statistics do not count what the data section holds ({statistics:?} against {expected:?})"));
        }
        self.statistics = true;
        self.group(offset, opcode, body_len)?;
        Ok(())
    }

    /// The footer: after a whole summary, pointing at it, with its CRC.
    fn footer(&mut self, offset: usize, body_len: usize, footer: mcap::records::Footer) -> Result<(), FlightLogError> {
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, problem));
        if body_len != 20 {
            return fail(self, format!("the footer is {} bytes long where it takes 20", body_len));
        }
        let missing = [
            (self.summary_schemas.len() != self.decoder.schemas.len(), "a schema"),
            (self.summary_channels.len() != self.decoder.channels.len(), "a channel"),
            (!self.statistics, "the statistics"),
            (self.chunk_indexes != self.chunks.len(), "a chunk index"),
            (self.summary_metadata_indexes != self.metadata_indexes.len(), "a metadata index"),
            (self.summary_attachment_indexes != self.attachment_indexes.len(), "an attachment index"),
            (self.summary_offsets != self.groups.len(), "a summary offset"),
        ];
        if let Some((_, what)) = missing.iter().find(|(missing, _)| *missing) {
            return fail(self, format!("the summary lacks {what}"));
        }
        let expected = mcap::records::Footer {
            summary_start: self.data_end as u64,
            summary_offset_start: self.summary_offset_start.unwrap_or(0) as u64,
            summary_crc: footer.summary_crc,
        };
        if footer.summary_crc == 0 {
            return fail(self, "the footer has no summary CRC (a Kestrel flight log always has one)".into());
        }
        if footer != expected {
            return fail(self, format!("the footer does not point at the summary: {footer:?} against {expected:?}"));
        }
        Ok(())
    }

    /// A summary record of `opcode` at `offset`: its group must come in the writer's order, and
    /// its extent is added to the group's.
    fn group(&mut self, offset: usize, opcode: u8, length: usize) -> Result<(), FlightLogError> {
        let rank = summary_rank(opcode).expect("a summary group");
        let extent = (RECORD_HEADER + length) as u64;
        match self.groups.last_mut() {
            Some((last, start, group_length)) if *last == opcode && *start + *group_length == offset as u64 => *group_length += extent,
            Some((last, ..)) if summary_rank(*last).is_some_and(|r| r >= rank) => {
                return Err(self.damaged(offset, format!("a record of kind {opcode:#04x} out of the summary's order")))
            }
            _ => self.groups.push((opcode, offset as u64, extent)),
        }
        Ok(())
    }

    /// The chunk before `offset`'s record has had all its message indexes.
    fn settle_owed(&mut self, offset: usize) -> Result<(), FlightLogError> {
        if let Some(owed) = self.owed.take() {
            if let Some(channel) = owed.expected.keys().next() {
                let chunk = self.chunks[owed.chunk].chunk_start_offset;
                return Err(self.damaged(offset, format!("the chunk at byte offset {chunk} has no message index for channel {channel}")));
            }
        }
        Ok(())
    }

    /// Inflate the chunk at `offset` (`record`, its header included; its CRC checked before any
    /// record is parsed) and take its records; what its chunk index must say about it.
    fn chunk(
        &mut self,
        offset: usize,
        header: &mcap::records::ChunkHeader,
        data_length: usize,
        record: &[u8],
    ) -> Result<mcap::records::ChunkIndex, FlightLogError> {
        let body_length = record.len() - RECORD_HEADER;
        let fail = |this: &Self, problem: String| Err(this.damaged(offset, format!("chunk: {problem}")));
        if header.uncompressed_crc == 0 {
            return fail(self, "it has no CRC (a Kestrel flight log always has one)".into());
        }
        if header.compression != "zstd" && !header.compression.is_empty() {
            return fail(self, format!("it is compressed with {:?}, which a Kestrel flight log never is", header.compression));
        }
        if body_length != 40 + header.compression.len() + data_length {
            return fail(
                self,
                format!(
                    "its record is {body_length} bytes long where its header and its {data_length} bytes of data take {}",
                    40 + header.compression.len() + data_length
                ),
            );
        }
        let mut expected: BTreeMap<u16, Vec<mcap::records::MessageIndexEntry>> = BTreeMap::new();
        let mut bounds: Option<(u64, u64)> = None;
        let decoder = &mut self.decoder;
        decoder.least_tick = None;
        each_chunk_record(self.path, offset, record, |at, record| {
            if let Record::Message { header, .. } = &record {
                expected
                    .entry(header.channel_id)
                    .or_default()
                    .push(mcap::records::MessageIndexEntry { log_time: header.log_time, offset: at });
                let t = header.log_time;
                bounds = Some(bounds.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
            }
            decoder.take(record)
        })?;
        let least_tick = self.decoder.least_tick;
        let (start, end) = bounds.unwrap_or((0, 0));
        if (header.message_start_time, header.message_end_time) != (start, end) {
            return fail(
                self,
                format!(
                    "its header says its messages span log times {}..{} where they span {start}..{end}",
                    header.message_start_time, header.message_end_time
                ),
            );
        }
        if let Some((a, b)) = bounds {
            self.message_bounds = Some(self.message_bounds.map_or((a, b), |(x, y)| (x.min(a), y.max(b))));
        }
        self.owed = Some(Owed { chunk: self.chunks.len(), expected, last_channel: None });
        self.spans.push(ChunkSpan { offset: offset as u64, length: record.len() as u64, least_tick });
        Ok(mcap::records::ChunkIndex {
            message_start_time: start,
            message_end_time: end,
            chunk_start_offset: offset as u64,
            chunk_length: record.len() as u64,
            message_index_offsets: BTreeMap::new(),
            message_index_length: 0,
            compression: header.compression.clone(),
            compressed_size: header.compressed_size,
            uncompressed_size: header.uncompressed_size,
        })
    }
}

/// Inflate the chunk record at `offset` of the log at `path` (`record`, its header included),
/// its CRC checked before any of its records is parsed, and hand `each` every record it holds
/// with its place in the chunk's data. A chunk of a Kestrel log holds schemas, channels and
/// messages only. Whatever cannot be read is named with the chunk's offset and the record's place.
pub(super) fn each_chunk_record(
    path: &Path,
    offset: usize,
    record: &[u8],
    mut each: impl FnMut(u64, Record<'_>) -> Result<(), String>,
) -> Result<(), FlightLogError> {
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_skip_start_magic(true)
        .with_skip_end_magic(true)
        .with_prevalidate_chunk_crcs(true)
        .with_record_length_limit(MAX_CHUNK as usize);
    let mut inner = mcap::sans_io::LinearReader::new_with_options(options);
    let mut source = record;
    let mut at = 0u64;
    while let Some(event) = inner.next_event() {
        let inside = |problem: String| FlightLogError::Damaged {
            path: path.display().to_string(),
            offset: offset as u64,
            problem: format!("inside the chunk, at byte {at} of its data: {problem}"),
        };
        match event {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(source.len());
                inner.insert(n).copy_from_slice(&source[..n]);
                inner.notify_read(n);
                source = &source[n..];
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => {
                if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE) {
                    return Err(inside(format!("a record of kind {opcode:#04x}, which a chunk of a Kestrel flight log never holds")));
                }
                let length = data.len();
                let parsed = mcap::parse_record(opcode, data)
                    .map_err(|e| inside(format!("a record of kind {opcode:#04x} cannot be parsed: {e}")))?;
                each(at, parsed).map_err(inside)?;
                at += (RECORD_HEADER + length) as u64;
            }
            Err(e) => {
                return Err(FlightLogError::Damaged {
                    path: path.display().to_string(),
                    offset: offset as u64,
                    problem: format!("chunk: {e}"),
                })
            }
        }
    }
    Ok(())
}

/// What the `mcap` reader's error at the record of kind `opcode` at `offset` means.
pub(super) fn explain(opcode: u8, offset: usize, e: mcap::McapError) -> String {
    match e {
        mcap::McapError::BadDataCrc { saved, calculated } => format!(
            "the data section's CRC does not match (stored {saved:08x}, computed {calculated:08x}): damaged somewhere before this data end record"
        ),
        mcap::McapError::BadSummaryCrc { saved, calculated } => format!(
            "the summary's CRC does not match (stored {saved:08x}, computed {calculated:08x}): damaged between the data end record and byte {}",
            offset + RECORD_HEADER + 16
        ),
        other => format!("a record of kind {opcode:#04x} cannot be read: {other}"),
    }
}

/// The summary's next index of a kind (`read` of them so far) must describe the data section's
/// record of the same place: `what` names (the index, the records, what it points at).
pub(super) fn next_summary_index<T: PartialEq + std::fmt::Debug>(
    records: &[T],
    read: &mut usize,
    index: T,
    (index_name, records_name, pointee): (&str, &str, &str),
) -> Result<(), String> {
    let Some(expected) = records.get(*read) else {
        return Err(format!("{index_name} {} of only {} {records_name}", *read + 1, records.len()));
    };
    if index != *expected {
        return Err(format!("{index_name} {} does not point at {pointee}: {index:?} against {expected:?}", *read + 1));
    }
    *read += 1;
    Ok(())
}

/// What a walk hands back: the record (every message, or only what is small), the ticks each
/// topic holds, and where the chunks are.
pub(super) struct Walked {
    pub(super) record: FlightRecord,
    pub(super) spans: Vec<ChunkSpan>,
}

/// The decoding of a log's chunks in file order: the schemas and channels they declare, and
/// each message into the record of the flight.
pub(super) struct Decoder {
    pub(super) into: FlightRecord,
    topic_of: BTreeMap<u16, usize>,
    pub(super) schemas: BTreeMap<u16, SchemaFacts>,
    pub(super) channels: BTreeMap<u16, mcap::records::Channel>,
    pub(super) message_counts: BTreeMap<u16, u64>,
    /// Each message of a per-tick topic is kept in `into`; else it is decoded (so checked) and
    /// only its tick noted in `coverage`. Events are always kept.
    keep_ticks: bool,
    pub(super) coverage: Coverage,
    /// The least tick of a per-tick message taken since it was last reset (a chunk's).
    pub(super) least_tick: Option<u64>,
}

impl Decoder {
    pub(super) fn new(keep_ticks: bool) -> Self {
        Self {
            into: FlightRecord::default(),
            topic_of: BTreeMap::new(),
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            message_counts: BTreeMap::new(),
            keep_ticks,
            coverage: Coverage::default(),
            least_tick: None,
        }
    }

    /// A schema, channel or message record of a chunk, decoded into the record of the flight.
    pub(super) fn take(&mut self, record: Record<'_>) -> Result<(), String> {
        let (schemas, channels) = (&mut self.schemas, &mut self.channels);
        match record {
            Record::Schema { header, data } => {
                let facts = (header.name.clone(), header.encoding.clone(), data.to_vec());
                if header.id == 0 || schemas.get(&header.id).is_some_and(|known| *known != facts) {
                    return Err(format!("schema {} ({:?}) declared twice, or with id 0", header.id, header.name));
                }
                schemas.insert(header.id, facts);
            }
            Record::Channel(channel) => {
                if !schemas.contains_key(&channel.schema_id) {
                    return Err(format!(
                        "channel {} ({:?}) of schema {}, which was never declared",
                        channel.id, channel.topic, channel.schema_id
                    ));
                }
                if channels.get(&channel.id).is_some_and(|known| *known != channel) {
                    return Err(format!("channel {} declared twice, differently", channel.id));
                }
                let later_generation = channel.topic.strip_prefix("/command/").is_some_and(|g| g.parse::<u64>().is_ok());
                if let Some(index) = TOPICS.iter().position(|t| *t == channel.topic).or(later_generation.then_some(COMMAND)) {
                    if channel.message_encoding != pb::ENCODING {
                        return Err(format!(
                            "channel {} ({:?}) has message encoding {:?}, where Kestrel's log is {:?} (a log of an earlier Kestrel, in JSON, is not read)",
                            channel.id, channel.topic, channel.message_encoding, pb::ENCODING
                        ));
                    }
                    if self.topic_of.insert(channel.id, index).is_none() && !later_generation {
                        self.into.topics.push(channel.topic.clone());
                    }
                }
                channels.insert(channel.id, channel);
            }
            Record::Message { header, data } => {
                if !channels.contains_key(&header.channel_id) {
                    return Err(format!("a message of channel {}, which was never declared", header.channel_id));
                }
                *self.message_counts.entry(header.channel_id).or_insert(0) += 1;
                let Some(&topic) = self.topic_of.get(&header.channel_id) else { return Ok(()) };
                self.message(topic, &data).map_err(|e| {
                    format!("message {} on {} is not a valid {} message: {e}", header.sequence, TOPICS[topic], &TOPICS[topic][1..])
                })?;
            }
            _ => {}
        }
        Ok(())
    }

    /// A message of Kestrel's topic `topic`: decoded, its tick noted, and kept.
    fn message(&mut self, topic: usize, data: &[u8]) -> Result<(), prost::DecodeError> {
        fn decode<T: Message + Default>(
            data: &[u8],
            keep: bool,
            target: &mut Vec<T>,
            tick: impl Fn(&T) -> u64,
        ) -> Result<u64, prost::DecodeError> {
            let message = T::decode(data)?;
            let at = tick(&message);
            if keep {
                target.push(message);
            }
            Ok(at)
        }
        let (keep, into) = (self.keep_ticks, &mut self.into);
        let tick = match topic {
            SENSORS => decode(data, keep, &mut into.sensors, |m| m.header.tick)?,
            TRUTH => {
                let tick = decode(data, keep, &mut into.truth, |m| m.header.tick)?;
                self.coverage.truth.insert(tick);
                tick
            }
            ESTIMATE => decode(data, keep, &mut into.estimate, |m| m.header.tick)?,
            COMMAND => decode(data, keep, &mut into.command, |m| m.header.tick)?,
            LEDGER_TOPIC => {
                let row = pb::DeadlineLedger::decode(data)?;
                self.coverage.ledger.insert(row.tick);
                if row.truth_digest.is_some() {
                    self.coverage.truth_digest.insert(row.tick);
                }
                self.coverage.digests |= row.truth_digest.is_some() || row.signal_digest.is_some();
                let tick = row.tick;
                if keep {
                    into.ledger.push(row);
                }
                tick
            }
            _ => {
                into.events.push(pb::Event::decode(data)?);
                return Ok(());
            }
        };
        let last = &mut self.coverage.last[topic];
        *last = Some(last.map_or(tick, |l| l.max(tick)));
        self.least_tick = Some(self.least_tick.map_or(tick, |l| l.min(tick)));
        Ok(())
    }
}
