//! Streaming reads: the selected messages of every file of a bag, merged into log-time order,
//! one message in memory per file (plus one decompressed MCAP chunk or one batch of sqlite
//! rows). Within a file, messages come in the order the file stores them (rosbag2 recorders
//! write in log-time order; each MCAP chunk is sorted); files are merged by log time, ties in
//! file order.

use super::mcap_file::McapSource;
use super::sqlite_file::SqliteSource;
use super::{Bag, BagError, RawMessage, Storage, TopicFilter};

enum Source {
    Mcap(McapSource),
    Sqlite(SqliteSource),
}

/// Iterator over the selected messages of a bag in log-time order ([`Bag::stream`]). A file's
/// fault is yielded as an `Err` once, at the point it was met; that file then ends, the other
/// files go on.
pub struct MessageStream {
    keep: Option<Vec<String>>,
    sources: Vec<Option<Source>>,
    heads: Vec<Option<RawMessage>>,
    faults: Vec<BagError>,
    started: bool,
    /// Bytes of the files finished so far.
    bytes: u64,
}

impl MessageStream {
    pub(super) fn new(bag: &Bag, topics: TopicFilter<'_>) -> MessageStream {
        let keep: Option<Vec<String>> = topics.map(|t| t.iter().map(|s| s.to_string()).collect());
        let mut faults = Vec::new();
        let mut sources = Vec::new();
        for (i, f) in bag.files.iter().enumerate() {
            let s = match bag.storage {
                Storage::Mcap => McapSource::open(f, i).map(Source::Mcap),
                Storage::Sqlite3 => SqliteSource::open(f, i, &|t| {
                    keep.as_ref().is_none_or(|k| k.iter().any(|x| x == t))
                })
                .map(Source::Sqlite),
            };
            match s {
                Ok(s) => sources.push(Some(s)),
                Err(e) => {
                    faults.push(e);
                    sources.push(None);
                }
            }
        }
        let heads = vec![None; sources.len()];
        MessageStream { keep, sources, heads, faults, started: false, bytes: 0 }
    }

    /// Bytes of the files read to their end (or to their fault) so far; all of them once the
    /// iterator is exhausted.
    pub fn bytes_read(&self) -> u64 {
        self.bytes
    }

    /// Refills the head of file `i`; a fault is queued and ends the file.
    fn advance(&mut self, i: usize) {
        let keep = &self.keep;
        let mut pred = |t: &str| keep.as_ref().is_none_or(|k| k.iter().any(|x| x == t));
        let Some(src) = self.sources[i].as_mut() else { return };
        let (r, bytes) = match src {
            Source::Mcap(s) => (s.next(&mut pred), s.bytes()),
            Source::Sqlite(s) => (s.next(), s.bytes),
        };
        match r {
            Ok(Some(m)) => self.heads[i] = Some(m),
            Ok(None) => {
                self.bytes += bytes;
                self.sources[i] = None;
            }
            Err(e) => {
                self.bytes += bytes;
                self.faults.push(e);
                self.sources[i] = None;
            }
        }
    }
}

impl Iterator for MessageStream {
    type Item = Result<RawMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        if !self.started {
            self.started = true;
            for i in 0..self.sources.len() {
                self.advance(i);
            }
        }
        if !self.faults.is_empty() {
            return Some(Err(self.faults.remove(0)));
        }
        let best = (0..self.heads.len())
            .filter(|&i| self.heads[i].is_some())
            .min_by_key(|&i| self.heads[i].as_ref().map(|m| m.log_time_ns))?;
        let m = self.heads[best].take();
        self.advance(best);
        m.map(Ok)
    }
}

#[cfg(test)]
mod tests {
    use crate::adapters::bag::{Bag, BagError, BagWriter};
    use crate::msgs::StringMsg;

    /// Two MCAP files with interleaved times in one directory (no metadata.yaml).
    fn two_files(dir: &std::path::Path) -> std::path::PathBuf {
        let bag = dir.join("bag");
        std::fs::create_dir(&bag).unwrap();
        for (k, name) in ["a", "b"].iter().enumerate() {
            let d = dir.join(name);
            let mut w = BagWriter::create(&d).unwrap();
            let t = w.add_topic::<StringMsg>(if k == 0 { "/even" } else { "/odd" }).unwrap();
            for i in 0..50i64 {
                let ns = 1_000 + (2 * i + k as i64) * 10;
                w.write(t, ns, &StringMsg { data: format!("{ns}") }).unwrap();
            }
            w.finish().unwrap();
            std::fs::rename(d.join(format!("{name}_0.mcap")), bag.join(format!("{name}.mcap")))
                .unwrap();
        }
        bag
    }

    #[test]
    fn merges_files_in_time_order_and_filters_topics() {
        let tmp = tempfile::tempdir().unwrap();
        let bag = Bag::open(two_files(tmp.path())).unwrap();
        let times: Vec<i64> = bag.stream(None).map(|m| m.unwrap().log_time_ns).collect();
        assert_eq!(times.len(), 100);
        assert!(times.windows(2).all(|w| w[0] < w[1]), "{times:?}");
        let read: Vec<i64> =
            bag.read(None).into_result().unwrap().iter().map(|m| m.log_time_ns).collect();
        assert_eq!(read, times);
        let odd: Vec<String> = bag
            .stream(Some(&["/odd"]))
            .map(|m| m.unwrap().decode::<StringMsg>(&bag).unwrap().data)
            .collect();
        assert_eq!(odd.len(), 50);
        assert_eq!(odd[0], "1010");
        let mut s = bag.stream(Some(&["/odd"]));
        s.by_ref().for_each(drop);
        assert_eq!(
            s.bytes_read(),
            bag.files.iter().map(|f| std::fs::metadata(f).unwrap().len()).sum::<u64>()
        );
    }

    #[test]
    fn a_fault_ends_its_file_once_and_the_other_file_goes_on() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = two_files(tmp.path());
        let a = dir.join("a.mcap");
        let data = std::fs::read(&a).unwrap();
        std::fs::write(&a, &data[..data.len() / 2]).unwrap();
        let bag = Bag::open(&dir).unwrap();
        let items: Vec<_> = bag.stream(None).collect();
        let faults: Vec<&BagError> = items.iter().filter_map(|r| r.as_ref().err()).collect();
        assert_eq!(faults.len(), 1, "{faults:?}");
        assert!(faults[0].to_string().contains("a.mcap: truncated at offset"), "{}", faults[0]);
        let odd =
            items.iter().filter_map(|r| r.as_ref().ok()).filter(|m| m.topic == "/odd").count();
        assert_eq!(odd, 50, "the intact file is read to its end");
    }
}
