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
                Storage::Sqlite3 => SqliteSource::open(f, i, &|t| keep.as_ref().is_none_or(|k| k.iter().any(|x| x == t))).map(Source::Sqlite),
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
        let best = (0..self.heads.len()).filter(|&i| self.heads[i].is_some()).min_by_key(|&i| self.heads[i].as_ref().map(|m| m.log_time_ns))?;
        let m = self.heads[best].take();
        self.advance(best);
        m.map(Ok)
    }
}
