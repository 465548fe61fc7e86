//! MCAP storage: the file is walked record by record (so faults name a byte offset); chunks are
//! decompressed (zstd, lz4) and CRC-checked by the `mcap` crate's `ChunkReader`.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use mcap::records::Record;

use super::{BagError, Location, RawMessage, TopicInfo};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;

#[derive(Default)]
struct Channels {
    schemas: HashMap<u16, String>,
    /// channel id → (topic, schema id, message encoding)
    channels: HashMap<u16, (String, u16, String)>,
}

impl Channels {
    fn take(&mut self, rec: &Record<'_>) {
        match rec {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) => {
                self.channels
                    .insert(c.id, (c.topic.clone(), c.schema_id, c.message_encoding.clone()));
            }
            _ => {}
        }
    }
    fn type_of(&self, schema_id: u16) -> String {
        self.schemas.get(&schema_id).cloned().unwrap_or_default()
    }
    fn topic_infos(&self) -> Vec<TopicInfo> {
        let mut v: Vec<TopicInfo> = self
            .channels
            .values()
            .map(|(topic, sid, enc)| TopicInfo {
                name: topic.clone(),
                ty: self.type_of(*sid),
                serialization_format: enc.clone(),
                message_count: None,
            })
            .collect();
        v.sort_by(|a, b| a.name.cmp(&b.name));
        v.dedup_by(|a, b| a.name == b.name);
        v
    }
}

fn io_err(path: &Path, e: impl ToString) -> BagError {
    BagError::Io { path: path.to_path_buf(), reason: e.to_string() }
}

/// Topics of one MCAP file: from its summary section when it has one (a seek to the end, no
/// full read), else from a linear scan of the schema and channel records.
pub(super) fn topics(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    if let Ok(Some(ch)) = summary_channels(path) {
        if !ch.channels.is_empty() {
            return Ok(ch.topic_infos());
        }
    }
    let mut ch = Channels::default();
    let mut sink = Vec::new();
    // A fault in the scan is reported by `read`; the topics seen before it still count.
    let _ = walk(path, 0, &mut |_| false, &mut sink, &mut ch);
    Ok(ch.topic_infos())
}

fn summary_channels(path: &Path) -> std::io::Result<Option<Channels>> {
    let mut f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    // Footer record: opcode (1) + length (8) + summary_start (8) + summary_offset_start (8) +
    // crc (4), then the magic (8).
    if len < 8 + 37 + 8 {
        return Ok(None);
    }
    f.seek(SeekFrom::Start(len - 37 - 8))?;
    let mut tail = [0u8; 45];
    f.read_exact(&mut tail)?;
    if tail[0] != OP_FOOTER || &tail[37..] != MAGIC {
        return Ok(None);
    }
    let summary_start = u64::from_le_bytes(tail[9..17].try_into().unwrap_or_default());
    if summary_start == 0 || summary_start >= len - 45 {
        return Ok(None);
    }
    let mut buf = vec![0u8; (len - 45 - summary_start) as usize];
    f.seek(SeekFrom::Start(summary_start))?;
    f.read_exact(&mut buf)?;
    let mut ch = Channels::default();
    let mut pos = 0usize;
    while pos + 9 <= buf.len() {
        let op = buf[pos];
        let n = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().unwrap_or_default());
        // A length that overflows or runs past the summary: the summary is damaged, the data
        // section is read instead.
        let Some(end) = usize::try_from(n).ok().and_then(|n| (pos + 9).checked_add(n)) else {
            return Ok(None);
        };
        let Some(body) = buf.get(pos + 9..end) else {
            return Ok(None);
        };
        if let Ok(rec) = mcap::parse_record(op, body) {
            ch.take(&rec);
        }
        pos = end;
    }
    Ok(Some(ch))
}

/// Reads the messages of the kept topics. Ok(bytes) or Err((bytes, fault)); messages before a
/// fault are pushed.
pub(super) fn read(
    path: &Path,
    file: usize,
    keep: &dyn Fn(&str) -> bool,
    out: &mut Vec<RawMessage>,
) -> Result<u64, (u64, BagError)> {
    let mut src = McapSource::open(path, file).map_err(|e| (0, e))?;
    loop {
        match src.next(&mut |t| keep(t)) {
            Ok(Some(m)) => out.push(m),
            Ok(None) => return Ok(src.bytes()),
            Err(e) => return Err((src.bytes(), e)),
        }
    }
}

fn walk(
    path: &Path,
    file: usize,
    keep: &mut dyn FnMut(&str) -> bool,
    out: &mut Vec<RawMessage>,
    ch: &mut Channels,
) -> Result<u64, (u64, BagError)> {
    let mut src = McapSource::open(path, file).map_err(|e| (0, e))?;
    let r = loop {
        match src.next(keep) {
            Ok(Some(m)) => out.push(m),
            Ok(None) => break Ok(src.bytes()),
            Err(e) => break Err((src.bytes(), e)),
        }
    };
    *ch = std::mem::take(&mut src.ch);
    r
}

/// One MCAP file read record by record through a buffered reader (memory: one record or one
/// decompressed chunk at a time). Messages of a chunk come out sorted by log time.
pub(super) struct McapSource {
    path: std::path::PathBuf,
    file: usize,
    reader: std::io::BufReader<std::fs::File>,
    len: u64,
    pos: u64,
    body: Vec<u8>,
    ch: Channels,
    pending: std::collections::VecDeque<RawMessage>,
    state: SourceState,
}

#[derive(PartialEq)]
enum SourceState {
    Start,
    Records,
    Done,
}

impl McapSource {
    pub(super) fn open(path: &Path, file: usize) -> Result<McapSource, BagError> {
        let f = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
        let len = f.metadata().map_err(|e| io_err(path, e))?.len();
        Ok(McapSource {
            path: path.to_path_buf(),
            file,
            reader: std::io::BufReader::with_capacity(1 << 20, f),
            len,
            pos: 0,
            body: Vec::new(),
            ch: Channels::default(),
            pending: Default::default(),
            state: SourceState::Start,
        })
    }

    /// Size of the file (what a full read covers).
    pub(super) fn bytes(&self) -> u64 {
        self.len
    }

    fn truncated(&mut self, at: u64, reason: &str) -> BagError {
        self.state = SourceState::Done;
        BagError::Truncated {
            path: self.path.clone(),
            at: Location::Offset(at),
            reason: reason.to_string(),
        }
    }

    fn corrupt(&mut self, at: u64, what: &'static str, reason: String) -> BagError {
        self.state = SourceState::Done;
        BagError::Corrupt { path: self.path.clone(), at: Location::Offset(at), what, reason }
    }

    fn message(
        &mut self,
        channel_id: u16,
        log_time: u64,
        data: &[u8],
        at: u64,
        keep: &mut dyn FnMut(&str) -> bool,
    ) -> Result<Option<RawMessage>, BagError> {
        let Some((topic, sid, _)) = self.ch.channels.get(&channel_id) else {
            return Err(self.corrupt(at, "message", format!("unknown channel {channel_id}")));
        };
        if !keep(topic) {
            return Ok(None);
        }
        // Nanoseconds since the epoch fit an i64 until the year 2262; a later one is damage.
        let Ok(log_time_ns) = i64::try_from(log_time) else {
            let reason = format!("log time {log_time} ns is beyond the year 2262");
            return Err(self.corrupt(at, "message", reason));
        };
        Ok(Some(RawMessage {
            topic: topic.clone(),
            ty: self.ch.type_of(*sid),
            log_time_ns,
            data: data.to_vec(),
            file: self.file,
            at: Location::Offset(at),
        }))
    }

    /// The next kept message, None at the end of the data section, or the fault that stops the
    /// file (after which it returns None).
    pub(super) fn next(
        &mut self,
        keep: &mut dyn FnMut(&str) -> bool,
    ) -> Result<Option<RawMessage>, BagError> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Ok(Some(m));
            }
            match self.state {
                SourceState::Done => return Ok(None),
                SourceState::Start => {
                    if self.len < MAGIC.len() as u64 {
                        return Err(self.truncated(0, "shorter than the MCAP magic"));
                    }
                    let mut magic = [0u8; 8];
                    if let Err(e) = self.reader.read_exact(&mut magic) {
                        self.state = SourceState::Done;
                        return Err(io_err(&self.path, e));
                    }
                    if &magic != MAGIC {
                        return Err(self.corrupt(
                            0,
                            "header",
                            "not an MCAP file (bad magic)".into(),
                        ));
                    }
                    self.pos = 8;
                    self.state = SourceState::Records;
                }
                SourceState::Records => {
                    let pos = self.pos;
                    if pos == self.len {
                        return Err(
                            self.truncated(pos, "file ends before the data-end/footer record")
                        );
                    }
                    if pos + 9 > self.len {
                        return Err(self.truncated(pos, "record header cut off"));
                    }
                    let mut head = [0u8; 9];
                    if let Err(e) = self.reader.read_exact(&mut head) {
                        self.state = SourceState::Done;
                        return Err(io_err(&self.path, e));
                    }
                    let op = head[0];
                    let n = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
                    let Some(end) = (pos + 9).checked_add(n).filter(|&e| e <= self.len) else {
                        return Err(self.truncated(pos, &format!("record (opcode {op:#04x}) of {n} bytes runs past the end of the file")));
                    };
                    let mut body = std::mem::take(&mut self.body);
                    body.resize(n as usize, 0);
                    if let Err(e) = self.reader.read_exact(&mut body) {
                        self.state = SourceState::Done;
                        return Err(io_err(&self.path, e));
                    }
                    self.pos = end;
                    let r = self.record(op, &body, pos, keep);
                    self.body = body;
                    if let Some(m) = r? {
                        return Ok(Some(m));
                    }
                }
            }
        }
    }

    fn record(
        &mut self,
        op: u8,
        body: &[u8],
        pos: u64,
        keep: &mut dyn FnMut(&str) -> bool,
    ) -> Result<Option<RawMessage>, BagError> {
        let rec = match mcap::parse_record(op, body) {
            Ok(r) => r,
            Err(e) => return Err(self.corrupt(pos, "record", e.to_string())),
        };
        match rec {
            Record::Schema { .. } | Record::Channel(_) => self.ch.take(&rec),
            Record::Message { header, data } => {
                return self.message(header.channel_id, header.log_time, &data, pos, keep)
            }
            Record::Chunk { header, data } => {
                let reader = match mcap::read::ChunkReader::new(header, &data) {
                    Ok(r) => r,
                    Err(e) => return Err(self.corrupt(pos, "chunk", e.to_string())),
                };
                // A chunk that fails (decompression, CRC) is dropped whole: its CRC is checked
                // only at its end, so its earlier messages cannot be trusted either.
                let mut got = Vec::new();
                for r in reader {
                    let r = match r {
                        Ok(r) => r,
                        Err(e) => return Err(self.corrupt(pos, "chunk", e.to_string())),
                    };
                    match r {
                        Record::Schema { .. } | Record::Channel(_) => self.ch.take(&r),
                        Record::Message { header, data } => {
                            if let Some(m) =
                                self.message(header.channel_id, header.log_time, &data, pos, keep)?
                            {
                                got.push(m);
                            }
                        }
                        _ => {}
                    }
                }
                got.sort_by_key(|m| m.log_time_ns);
                self.pending.extend(got);
            }
            Record::DataEnd(_) | Record::Footer(_) => self.state = SourceState::Done,
            _ => {}
        }
        Ok(None)
    }
}
