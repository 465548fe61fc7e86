//! rosbag2 reading without ROS: MCAP (plain, zstd or lz4 chunks) and sqlite3 (.db3) storage.
//!
//! [`Bag::open`] takes a bag directory (its `metadata.yaml` names the storage and the files; a
//! directory without one is scanned for `*.mcap` / `*.db3`) or a single `.mcap` / `.db3` file.
//! [`Bag::read`] returns the messages of the selected topics in log-time order across all files
//! (stable: equal times keep file order), each with its topic, ROS type, log time and the raw
//! CDR payload (4-byte encapsulation header included), plus the faults met on the way
//! ([`BagRead::errors`]): a truncated file, a corrupt chunk or row stops that file, and the
//! messages read before the fault stay in [`BagRead::messages`]. [`RawMessage::decode`]
//! deserialises a payload into one of the node's message structs after checking the topic's
//! type ([`RosType`]).
//!
//! [`Bag::read`] holds the selected messages in memory (an episode is tens of MB);
//! [`Bag::stream`] yields them one at a time in the same order (one record, MCAP chunk or batch
//! of sqlite rows per file in memory), for bags of any size. Files are read record by record
//! through a buffer so that errors can name a byte offset. [`BagWriter`] writes rosbag2 MCAP
//! bags (metadata.yaml + .mcap with full `ros2msg` schemas).

mod mcap_file;
mod schemas;
mod sqlite_file;
mod stream;
pub mod writer;

pub use stream::MessageStream;
pub use writer::{BagWriter, TopicId};

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use thiserror::Error;

pub use crate::msgs::RosType;

/// Where a message (or a fault) sits in its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// MCAP: byte offset of the record (for a message inside a chunk, the chunk record's offset).
    Offset(u64),
    /// sqlite3: `messages.id`.
    Row(i64),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Offset(o) => write!(f, "offset {o}"),
            Location::Row(r) => write!(f, "row {r}"),
        }
    }
}

#[derive(Debug, Error)]
pub enum BagError {
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("{path}: metadata.yaml: {reason}")]
    Metadata { path: PathBuf, reason: String },
    #[error("{path}: unknown storage id '{id}' (supported: mcap, sqlite3)")]
    UnknownStorage { path: PathBuf, id: String },
    #[error("{path}: unsupported: {reason}")]
    Unsupported { path: PathBuf, reason: String },
    #[error("{path}: truncated at {at}: {reason}")]
    Truncated { path: PathBuf, at: Location, reason: String },
    #[error("{path}: corrupt {what} at {at}: {reason}")]
    Corrupt { path: PathBuf, at: Location, what: &'static str, reason: String },
    #[error("{path}: topic '{topic}' has type {found}, not {expected}")]
    WrongType { path: PathBuf, topic: String, expected: &'static str, found: String },
    #[error("{path} at {at}: topic '{topic}' ({ty}): cannot decode CDR: {source}")]
    Decode { path: PathBuf, at: Location, topic: String, ty: String, source: CdrError },
    #[error("{path}: topic '{topic}' not in the bag (topics: {available:?})")]
    MissingTopic { path: PathBuf, topic: String, available: Vec<String> },
}

/// Storage plugin of a bag file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    Mcap,
    Sqlite3,
}

impl Storage {
    fn from_id(id: &str, path: &Path) -> Result<Self, BagError> {
        match id {
            "mcap" => Ok(Storage::Mcap),
            "sqlite3" => Ok(Storage::Sqlite3),
            _ => Err(BagError::UnknownStorage { path: path.to_path_buf(), id: id.to_string() }),
        }
    }
    fn from_extension(path: &Path) -> Result<Self, BagError> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("mcap") => Ok(Storage::Mcap),
            Some("db3") => Ok(Storage::Sqlite3),
            other => Err(BagError::UnknownStorage {
                path: path.to_path_buf(),
                id: other.unwrap_or("").to_string(),
            }),
        }
    }
}

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    pub name: String,
    /// ROS 2 type name, e.g. `sensor_msgs/msg/PointCloud2`.
    pub ty: String,
    /// `cdr` for every bag ROS 2 writes.
    pub serialization_format: String,
    /// From metadata.yaml or counted while reading (None when not known yet).
    pub message_count: Option<u64>,
}

/// A message as stored: raw CDR with its 4-byte encapsulation header.
#[derive(Debug, Clone, PartialEq)]
pub struct RawMessage {
    pub topic: String,
    pub ty: String,
    /// Log (receive) time, nanoseconds since the epoch.
    pub log_time_ns: i64,
    pub data: Vec<u8>,
    /// Index into [`Bag::files`].
    pub file: usize,
    pub at: Location,
}

/// Why a CDR payload did not decode.
#[derive(Debug, Error)]
pub enum CdrError {
    #[error("payload of {0} bytes has no encapsulation header")]
    NoHeader(usize),
    #[error("unsupported encapsulation {0:02x} {1:02x} (only plain CDR)")]
    Encapsulation(u8, u8),
    #[error(transparent)]
    Body(#[from] cdr_encoding::Error),
}

/// Strips the CDR encapsulation header and deserialises (little or big endian).
pub fn decode_cdr<T: DeserializeOwned>(data: &[u8]) -> Result<T, CdrError> {
    if data.len() < 4 {
        return Err(CdrError::NoHeader(data.len()));
    }
    let body = &data[4..];
    match (data[0], data[1]) {
        (0, 1) | (0, 3) => Ok(cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)?.0),
        (0, 0) | (0, 2) => Ok(cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body)?.0),
        (a, b) => Err(CdrError::Encapsulation(a, b)),
    }
}

/// An opened bag: its files and topics (nothing read yet beyond metadata and the topic tables).
#[derive(Debug, Clone)]
pub struct Bag {
    pub path: PathBuf,
    pub storage: Storage,
    pub files: Vec<PathBuf>,
    topics: BTreeMap<String, TopicInfo>,
}

/// The result of reading: messages in log-time order and the faults met (one per bad file).
#[derive(Debug, Default)]
pub struct BagRead {
    pub messages: Vec<RawMessage>,
    pub errors: Vec<BagError>,
    /// Bytes of the files read.
    pub bytes: u64,
}

impl BagRead {
    /// Ok when no fault was met.
    pub fn into_result(mut self) -> Result<Vec<RawMessage>, BagError> {
        if self.errors.is_empty() {
            Ok(self.messages)
        } else {
            Err(self.errors.remove(0))
        }
    }
}

impl RawMessage {
    /// Deserialises the payload as `T`, after checking that the topic carries `T::TYPE_NAME`.
    pub fn decode<T: RosType>(&self, bag: &Bag) -> Result<T, BagError> {
        let path = bag.files.get(self.file).cloned().unwrap_or_else(|| bag.path.clone());
        if self.ty != T::TYPE_NAME {
            return Err(BagError::WrongType {
                path,
                topic: self.topic.clone(),
                expected: T::TYPE_NAME,
                found: self.ty.clone(),
            });
        }
        decode_cdr::<T>(&self.data).map_err(|source| BagError::Decode {
            path,
            at: self.at,
            topic: self.topic.clone(),
            ty: self.ty.clone(),
            source,
        })
    }
}

/// Message filter of [`Bag::read`]: `None` = every topic.
pub type TopicFilter<'a> = Option<&'a [&'a str]>;

impl Bag {
    /// Opens a bag directory or a single `.mcap` / `.db3` file and reads its topic list.
    pub fn open(path: impl AsRef<Path>) -> Result<Bag, BagError> {
        let path = path.as_ref().to_path_buf();
        let io = |reason: String| BagError::Io { path: path.clone(), reason };
        let meta = path.join("metadata.yaml");
        let (storage, files, mut topics) = if path.is_dir() && meta.is_file() {
            read_metadata(&path, &meta)?
        } else if path.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(&path)
                .map_err(|e| io(e.to_string()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("mcap" | "db3")))
                .collect();
            files.sort();
            let Some(first) = files.first() else {
                return Err(io("no metadata.yaml and no .mcap or .db3 file".into()));
            };
            let storage = Storage::from_extension(first)?;
            if files.iter().any(|f| Storage::from_extension(f).ok() != Some(storage)) {
                return Err(BagError::Unsupported {
                    path: path.clone(),
                    reason: "a mix of .mcap and .db3 files".into(),
                });
            }
            (storage, files, BTreeMap::new())
        } else if path.is_file() {
            (Storage::from_extension(&path)?, vec![path.clone()], BTreeMap::new())
        } else {
            return Err(io("no such file or directory".into()));
        };
        // Types per topic from the files themselves (authoritative; metadata may be absent).
        for f in &files {
            let found = match storage {
                Storage::Mcap => mcap_file::topics(f)?,
                Storage::Sqlite3 => sqlite_file::topics(f)?,
            };
            for t in found {
                match topics.get_mut(&t.name) {
                    Some(existing) if existing.ty != t.ty => {
                        return Err(BagError::Metadata {
                            path: f.clone(),
                            reason: format!(
                                "topic '{}' has type {} here but {} elsewhere",
                                t.name, t.ty, existing.ty
                            ),
                        })
                    }
                    Some(_) => {}
                    None => {
                        topics.insert(t.name.clone(), t);
                    }
                }
            }
        }
        Ok(Bag { path, storage, files, topics })
    }

    pub fn topics(&self) -> impl Iterator<Item = &TopicInfo> {
        self.topics.values()
    }

    pub fn topic(&self, name: &str) -> Option<&TopicInfo> {
        self.topics.get(name)
    }

    /// ROS type of `topic`.
    pub fn type_of(&self, topic: &str) -> Option<&str> {
        self.topics.get(topic).map(|t| t.ty.as_str())
    }

    /// Errors when `topic` is present with another type than `T` (absent is fine: returns false).
    pub fn check_type<T: RosType>(&self, topic: &str) -> Result<bool, BagError> {
        match self.topics.get(topic) {
            None => Ok(false),
            Some(t) if t.ty == T::TYPE_NAME => Ok(true),
            Some(t) => Err(BagError::WrongType {
                path: self.path.clone(),
                topic: topic.to_string(),
                expected: T::TYPE_NAME,
                found: t.ty.clone(),
            }),
        }
    }

    /// Streams the messages of `topics` (all when `None`) from every file, merged in log-time
    /// order, without holding the bag in memory.
    pub fn stream(&self, topics: TopicFilter<'_>) -> MessageStream {
        MessageStream::new(self, topics)
    }

    /// Reads the messages of `topics` (all when `None`) from every file, in log-time order.
    pub fn read(&self, topics: TopicFilter<'_>) -> BagRead {
        let mut out = BagRead::default();
        for (i, f) in self.files.iter().enumerate() {
            let keep = |t: &str| topics.is_none_or(|ts| ts.contains(&t));
            let res = match self.storage {
                Storage::Mcap => mcap_file::read(f, i, &keep, &mut out.messages),
                Storage::Sqlite3 => sqlite_file::read(f, i, &keep, &mut out.messages),
            };
            match res {
                Ok(bytes) => out.bytes += bytes,
                Err((bytes, e)) => {
                    out.bytes += bytes;
                    out.errors.push(e);
                }
            }
        }
        out.messages.sort_by_key(|m| m.log_time_ns);
        out
    }
}

type BagLayout = (Storage, Vec<PathBuf>, BTreeMap<String, TopicInfo>);

fn read_metadata(dir: &Path, meta: &Path) -> Result<BagLayout, BagError> {
    use serde_norway::Value;
    let err = |reason: String| BagError::Metadata { path: dir.to_path_buf(), reason };
    let text = std::fs::read_to_string(meta).map_err(|e| err(e.to_string()))?;
    let doc: Value = serde_norway::from_str(&text).map_err(|e| err(e.to_string()))?;
    let info = doc
        .get("rosbag2_bagfile_information")
        .ok_or_else(|| err("no rosbag2_bagfile_information".into()))?;
    let id = info
        .get("storage_identifier")
        .and_then(Value::as_str)
        .ok_or_else(|| err("no storage_identifier".into()))?;
    let storage = Storage::from_id(id, dir)?;
    if let Some(mode) = info.get("compression_mode").and_then(Value::as_str) {
        if !mode.is_empty()
            && !mode.eq_ignore_ascii_case("none")
            && !mode.eq_ignore_ascii_case("message")
        {
            return Err(BagError::Unsupported {
                path: dir.to_path_buf(),
                reason: format!("compression_mode '{mode}' (whole-file compression); decompress the files first"),
            });
        }
        if mode.eq_ignore_ascii_case("message") {
            return Err(BagError::Unsupported {
                path: dir.to_path_buf(),
                reason: "per-message compression".into(),
            });
        }
    }
    let rel = info
        .get("relative_file_paths")
        .and_then(Value::as_sequence)
        .ok_or_else(|| err("no relative_file_paths".into()))?;
    let mut files = Vec::new();
    for r in rel {
        let r = r.as_str().ok_or_else(|| err("relative_file_paths holds a non-string".into()))?;
        files.push(dir.join(r));
    }
    if files.is_empty() {
        return Err(err("relative_file_paths is empty".into()));
    }
    let mut topics = BTreeMap::new();
    if let Some(seq) = info.get("topics_with_message_count").and_then(Value::as_sequence) {
        for t in seq {
            let md = t.get("topic_metadata");
            let name = md.and_then(|m| m.get("name")).and_then(Value::as_str);
            let ty = md.and_then(|m| m.get("type")).and_then(Value::as_str);
            if let (Some(name), Some(ty)) = (name, ty) {
                let fmt = md
                    .and_then(|m| m.get("serialization_format"))
                    .and_then(Value::as_str)
                    .unwrap_or("cdr");
                topics.insert(
                    name.to_string(),
                    TopicInfo {
                        name: name.to_string(),
                        ty: ty.to_string(),
                        serialization_format: fmt.to_string(),
                        message_count: t.get("message_count").and_then(Value::as_u64),
                    },
                );
            }
        }
    }
    Ok((storage, files, topics))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_header_is_checked_and_both_byte_orders_decode() {
        // std_msgs/String "hi": length 3 (incl. NUL), then the bytes.
        let le = [0u8, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0];
        assert_eq!(decode_cdr::<crate::msgs::StringMsg>(&le).unwrap().data, "hi");
        let be = [0u8, 0, 0, 0, 0, 0, 0, 3, b'h', b'i', 0];
        assert_eq!(decode_cdr::<crate::msgs::StringMsg>(&be).unwrap().data, "hi");
        assert!(decode_cdr::<crate::msgs::StringMsg>(&le[..3])
            .unwrap_err()
            .to_string()
            .contains("encapsulation"));
        let xcdr2 = [0u8, 7, 0, 0, 3, 0, 0, 0, b'h', b'i', 0];
        assert!(decode_cdr::<crate::msgs::StringMsg>(&xcdr2)
            .unwrap_err()
            .to_string()
            .contains("unsupported"));
        // A length running past the payload is an error, not a panic.
        let cut = [0u8, 1, 0, 0, 200, 0, 0, 0, b'h'];
        assert!(decode_cdr::<crate::msgs::StringMsg>(&cut).is_err());
    }

    #[test]
    fn missing_paths_and_unknown_extensions_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(Bag::open(dir.path().join("nope")), Err(BagError::Io { .. })));
        assert!(matches!(Bag::open(dir.path()), Err(BagError::Io { .. })), "empty dir");
        let f = dir.path().join("x.bag");
        std::fs::write(&f, b"ROSBAG V2.0").unwrap();
        assert!(matches!(Bag::open(&f), Err(BagError::UnknownStorage { .. })));
        let m = dir.path().join("x.mcap");
        std::fs::write(&m, b"not an mcap file at all").unwrap();
        let r = Bag::open(&m).unwrap().read(None);
        assert!(
            matches!(&r.errors[..], [BagError::Corrupt { at: Location::Offset(0), .. }]),
            "{:?}",
            r.errors
        );
    }
}
