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
    BagError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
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
        let n = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().unwrap_or_default()) as usize;
        let Some(body) = buf.get(pos + 9..pos + 9 + n) else {
            break;
        };
        if let Ok(rec) = mcap::parse_record(op, body) {
            ch.take(&rec);
        }
        pos += 9 + n;
    }
    Ok(Some(ch))
}

/// Reads the messages of the kept topics. Ok(bytes) or Err((bytes, fault)); messages before a
/// fault are pushed.
pub(super) fn read(path: &Path, file: usize, keep: &dyn Fn(&str) -> bool, out: &mut Vec<RawMessage>) -> Result<u64, (u64, BagError)> {
    let mut ch = Channels::default();
    walk(path, file, &mut |t| keep(t), out, &mut ch)
}

fn walk(
    path: &Path,
    file: usize,
    keep: &mut dyn FnMut(&str) -> bool,
    out: &mut Vec<RawMessage>,
    ch: &mut Channels,
) -> Result<u64, (u64, BagError)> {
    let buf = std::fs::read(path).map_err(|e| (0, io_err(path, e)))?;
    let bytes = buf.len() as u64;
    let fail = |e: BagError| (bytes, e);
    let truncated = |at: usize, reason: &str| {
        fail(BagError::Truncated {
            path: path.to_path_buf(),
            at: Location::Offset(at as u64),
            reason: reason.to_string(),
        })
    };
    if buf.len() < MAGIC.len() {
        return Err(truncated(0, "shorter than the MCAP magic"));
    }
    if &buf[..8] != MAGIC {
        return Err(fail(BagError::Corrupt {
            path: path.to_path_buf(),
            at: Location::Offset(0),
            what: "header",
            reason: "not an MCAP file (bad magic)".into(),
        }));
    }
    let mut pos = 8usize;
    let mut push =
        |ch: &Channels, channel_id: u16, log_time: u64, data: &[u8], at: usize, out: &mut Vec<RawMessage>| -> Result<(), BagError> {
            let Some((topic, sid, _)) = ch.channels.get(&channel_id) else {
                return Err(BagError::Corrupt {
                    path: path.to_path_buf(),
                    at: Location::Offset(at as u64),
                    what: "message",
                    reason: format!("unknown channel {channel_id}"),
                });
            };
            if keep(topic) {
                out.push(RawMessage {
                    topic: topic.clone(),
                    ty: ch.type_of(*sid),
                    log_time_ns: log_time as i64,
                    data: data.to_vec(),
                    file,
                    at: Location::Offset(at as u64),
                });
            }
            Ok(())
        };
    loop {
        if pos == buf.len() {
            return Err(truncated(pos, "file ends before the data-end/footer record"));
        }
        if pos + 9 > buf.len() {
            return Err(truncated(pos, "record header cut off"));
        }
        let op = buf[pos];
        let n = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().unwrap_or_default());
        let end = (pos as u64 + 9).checked_add(n).filter(|&e| e <= buf.len() as u64);
        let Some(end) = end else {
            return Err(truncated(
                pos,
                &format!("record (opcode {op:#04x}) of {n} bytes runs past the end of the file"),
            ));
        };
        let end = end as usize;
        let body = &buf[pos + 9..end];
        let rec = mcap::parse_record(op, body).map_err(|e| {
            fail(BagError::Corrupt {
                path: path.to_path_buf(),
                at: Location::Offset(pos as u64),
                what: "record",
                reason: e.to_string(),
            })
        })?;
        match rec {
            Record::Schema { .. } | Record::Channel(_) => ch.take(&rec),
            Record::Message { header, data } => {
                push(ch, header.channel_id, header.log_time, &data, pos, out).map_err(fail)?;
            }
            Record::Chunk { header, data } => {
                let reader = mcap::read::ChunkReader::new(header, &data).map_err(|e| {
                    fail(BagError::Corrupt {
                        path: path.to_path_buf(),
                        at: Location::Offset(pos as u64),
                        what: "chunk",
                        reason: e.to_string(),
                    })
                })?;
                // A chunk that fails (decompression, CRC) is dropped whole: its CRC is checked
                // only at its end, so its earlier messages cannot be trusted either.
                let before = out.len();
                for r in reader {
                    let r = match r {
                        Ok(r) => r,
                        Err(e) => {
                            out.truncate(before);
                            return Err(fail(BagError::Corrupt {
                                path: path.to_path_buf(),
                                at: Location::Offset(pos as u64),
                                what: "chunk",
                                reason: e.to_string(),
                            }));
                        }
                    };
                    match r {
                        Record::Schema { .. } | Record::Channel(_) => ch.take(&r),
                        Record::Message { header, data } => {
                            push(ch, header.channel_id, header.log_time, &data, pos, out).map_err(fail)?;
                        }
                        _ => {}
                    }
                }
            }
            Record::DataEnd(_) | Record::Footer(_) => return Ok(bytes),
            _ => {}
        }
        pos = end;
    }
}
