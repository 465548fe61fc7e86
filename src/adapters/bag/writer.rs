//! rosbag2 MCAP writing: a bag directory with one `.mcap` file (chunked, zstd, summary and
//! message indexes, `ros2` profile) and a `metadata.yaml` (rosbag2 version 9), as `ros2 bag
//! record` writes them. Schemas carry the full `ros2msg` definitions ([`super::schemas`]), so
//! readers that build types from the bag (PyPI `rosbags`' AnyReader, Foxglove) need nothing else.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{schemas, BagError, RosType};

/// A topic added to a [`BagWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicId(u16);

struct TopicStats {
    name: String,
    ty: String,
    count: u64,
}

/// Writes one rosbag2 bag (directory) with MCAP storage.
pub struct BagWriter {
    dir: PathBuf,
    file_name: String,
    mcap: Option<mcap::Writer<BufWriter<File>>>,
    topics: BTreeMap<u16, TopicStats>,
    sequence: u32,
    first_ns: Option<i64>,
    last_ns: Option<i64>,
}

fn werr(path: &Path, e: impl ToString) -> BagError {
    BagError::Io { path: path.to_path_buf(), reason: e.to_string() }
}

impl BagWriter {
    /// Creates the bag directory `dir` (it must not exist yet) and its `.mcap` file, with zstd
    /// chunks.
    pub fn create(dir: impl AsRef<Path>) -> Result<BagWriter, BagError> {
        Self::create_with(dir, Some(mcap::Compression::Zstd))
    }

    /// As [`BagWriter::create`], with the chunk compression given (None = uncompressed chunks,
    /// what `ros2 bag record` writes by default).
    pub fn create_with(
        dir: impl AsRef<Path>,
        compression: Option<mcap::Compression>,
    ) -> Result<BagWriter, BagError> {
        let dir = dir.as_ref().to_path_buf();
        if dir.exists() {
            return Err(werr(&dir, "already exists; choose a new output bag directory"));
        }
        std::fs::create_dir_all(&dir).map_err(|e| werr(&dir, e))?;
        let stem =
            dir.file_name().map_or_else(|| "bag".to_string(), |n| n.to_string_lossy().into_owned());
        let file_name = format!("{stem}_0.mcap");
        let path = dir.join(&file_name);
        let f = File::create(&path).map_err(|e| werr(&path, e))?;
        let mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("pdfactor ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .create(BufWriter::new(f))
            .map_err(|e| werr(&path, e))?;
        Ok(BagWriter {
            dir,
            file_name,
            mcap: Some(mcap),
            topics: BTreeMap::new(),
            sequence: 0,
            first_ns: None,
            last_ns: None,
        })
    }

    /// The bag directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn path(&self) -> PathBuf {
        self.dir.join(&self.file_name)
    }

    fn mcap(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>, BagError> {
        let path = self.path();
        self.mcap.as_mut().ok_or_else(|| werr(&path, "bag already finished"))
    }

    /// Adds a topic of type `T` (schema: its full message definition).
    pub fn add_topic<T: RosType>(&mut self, name: &str) -> Result<TopicId, BagError> {
        let path = self.path();
        let def = schemas::definition(T::TYPE_NAME).ok_or_else(|| BagError::Unsupported {
            path: path.clone(),
            reason: format!("no message definition for {}", T::TYPE_NAME),
        })?;
        let w = self.mcap()?;
        let schema =
            w.add_schema(T::TYPE_NAME, "ros2msg", def.as_bytes()).map_err(|e| werr(&path, e))?;
        let meta = BTreeMap::from([("offered_qos_profiles".to_string(), String::new())]);
        let id = w.add_channel(schema, name, "cdr", &meta).map_err(|e| werr(&path, e))?;
        self.topics.insert(
            id,
            TopicStats { name: name.to_string(), ty: T::TYPE_NAME.to_string(), count: 0 },
        );
        Ok(TopicId(id))
    }

    /// Writes `msg` as little-endian CDR (with its encapsulation header) at `log_time_ns`.
    pub fn write<T: RosType + Serialize>(
        &mut self,
        topic: TopicId,
        log_time_ns: i64,
        msg: &T,
    ) -> Result<(), BagError> {
        let path = self.path();
        let mut data = vec![0u8, 1, 0, 0];
        data.extend(
            cdr_encoding::to_vec::<T, byteorder::LittleEndian>(msg)
                .map_err(|e| werr(&path, format!("serialising {}: {e}", T::TYPE_NAME)))?,
        );
        let t = u64::try_from(log_time_ns)
            .map_err(|_| werr(&path, format!("negative log time {log_time_ns}")))?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: topic.0,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.mcap()?.write_to_known_channel(&header, &data).map_err(|e| werr(&path, e))?;
        if let Some(s) = self.topics.get_mut(&topic.0) {
            s.count += 1;
        }
        self.first_ns = Some(self.first_ns.map_or(log_time_ns, |f| f.min(log_time_ns)));
        self.last_ns = Some(self.last_ns.map_or(log_time_ns, |l| l.max(log_time_ns)));
        Ok(())
    }

    /// Messages written so far on `topic`.
    pub fn count(&self, topic: TopicId) -> u64 {
        self.topics.get(&topic.0).map_or(0, |s| s.count)
    }

    /// Finishes the MCAP file (summary, indexes) and writes `metadata.yaml`.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        let path = self.path();
        if let Some(mut w) = self.mcap.take() {
            w.finish().map_err(|e| werr(&path, e))?;
        }
        let start = self.first_ns.unwrap_or(0);
        let duration = self.last_ns.unwrap_or(start) - start;
        let total: u64 = self.topics.values().map(|s| s.count).sum();
        let mut y = String::from(
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n",
        );
        y += &format!("  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n");
        y += &format!("  message_count: {total}\n  topics_with_message_count:\n");
        for s in self.topics.values() {
            y += &format!(
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles: []\n        type_description_hash: ''\n      message_count: {}\n",
                yaml_str(&s.name), s.ty, s.count
            );
        }
        if self.topics.is_empty() {
            y = y.replace("  topics_with_message_count:\n", "  topics_with_message_count: []\n");
        }
        y += "  compression_format: ''\n  compression_mode: ''\n";
        y += &format!("  relative_file_paths:\n    - {}\n", yaml_str(&self.file_name));
        y += &format!(
            "  files:\n    - path: {}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {duration}\n      message_count: {total}\n",
            yaml_str(&self.file_name)
        );
        y += "  custom_data: ~\n  ros_distro: jazzy\n";
        let meta = self.dir.join("metadata.yaml");
        std::fs::write(&meta, y).map_err(|e| werr(&meta, e))?;
        Ok(self.dir.clone())
    }
}

/// A YAML single-quoted scalar.
fn yaml_str(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::adapters::bag::Bag;
    use crate::msgs::{KeyframeAction, PolicyStatus};

    #[test]
    fn written_bags_read_back_with_metadata_and_types() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("out");
        let mut w = BagWriter::create(&dir).unwrap();
        let a = w.add_topic::<KeyframeAction>("/pdfactor/action").unwrap();
        let s = w.add_topic::<PolicyStatus>("/pdfactor/status").unwrap();
        for i in 0..3 {
            let act = KeyframeAction {
                sequence: i,
                instruction: "pick it's".into(),
                ..KeyframeAction::default()
            };
            w.write(a, 1_000 + i as i64, &act).unwrap();
        }
        w.write(s, 999, &PolicyStatus { reason: "waiting".into(), ..PolicyStatus::default() })
            .unwrap();
        assert_eq!(w.count(a), 3);
        w.finish().unwrap();
        assert!(BagWriter::create(&dir).is_err(), "existing directories are not overwritten");
        let bag = Bag::open(&dir).unwrap();
        assert_eq!(bag.topic("/pdfactor/action").and_then(|t| t.message_count), Some(3));
        let msgs = bag.read(None).into_result().unwrap();
        assert_eq!(msgs.len(), 4);
        assert_eq!(msgs[0].topic, "/pdfactor/status");
        let back: KeyframeAction = msgs[3].decode(&bag).unwrap();
        assert_eq!((back.sequence, back.instruction.as_str()), (2, "pick it's"));
    }
}
