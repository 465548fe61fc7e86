//! sqlite3 storage (.db3): tables `topics(id, name, type, serialization_format, …)` and
//! `messages(id, topic_id, timestamp, data)`. Faults name the `messages.id` row reached.

use std::collections::HashMap;
use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use super::{BagError, Location, RawMessage, TopicInfo};

fn open(path: &Path) -> Result<Connection, BagError> {
    if !path.is_file() {
        return Err(BagError::Io { path: path.to_path_buf(), reason: "no such file".into() });
    }
    Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .map_err(|e| BagError::Io { path: path.to_path_buf(), reason: e.to_string() })
}

fn corrupt(path: &Path, at: Location, e: impl ToString) -> BagError {
    let reason = e.to_string();
    if reason.contains("malformed")
        || reason.contains("not a database")
        || reason.contains("short read")
    {
        BagError::Truncated { path: path.to_path_buf(), at, reason }
    } else {
        BagError::Corrupt { path: path.to_path_buf(), at, what: "database", reason }
    }
}

fn topic_table(path: &Path, conn: &Connection) -> Result<HashMap<i64, TopicInfo>, BagError> {
    let at = Location::Row(0);
    let mut stmt = conn
        .prepare("SELECT id, name, type, serialization_format FROM topics")
        .map_err(|e| corrupt(path, at, format!("topics table: {e}")))?;
    let rows = stmt
        .query_map([], |r| {
            Ok((
                r.get::<_, i64>(0)?,
                TopicInfo {
                    name: r.get(1)?,
                    ty: r.get(2)?,
                    serialization_format: r.get(3)?,
                    message_count: None,
                },
            ))
        })
        .map_err(|e| corrupt(path, at, format!("topics table: {e}")))?;
    let mut out = HashMap::new();
    for r in rows {
        let (id, t) = r.map_err(|e| corrupt(path, at, format!("topics table: {e}")))?;
        out.insert(id, t);
    }
    Ok(out)
}

pub(super) fn topics(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let conn = open(path)?;
    let mut v: Vec<TopicInfo> = topic_table(path, &conn)?.into_values().collect();
    v.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(v)
}

pub(super) fn read(
    path: &Path,
    file: usize,
    keep: &dyn Fn(&str) -> bool,
    out: &mut Vec<RawMessage>,
) -> Result<u64, (u64, BagError)> {
    let mut src = SqliteSource::open(path, file, keep).map_err(|e| (0, e))?;
    loop {
        match src.next() {
            Ok(Some(m)) => out.push(m),
            Ok(None) => return Ok(src.bytes),
            Err(e) => return Err((src.bytes, e)),
        }
    }
}

/// Rows fetched per query of [`SqliteSource`].
const BATCH: usize = 64;

/// One .db3 file read in time order (`ORDER BY timestamp, id`), a batch of rows at a time
/// (keyset pagination), so a large bag is never held in memory.
pub(super) struct SqliteSource {
    path: std::path::PathBuf,
    file: usize,
    conn: Option<Connection>,
    topics: HashMap<i64, TopicInfo>,
    ids: String,
    /// (timestamp, id) of the last row returned.
    after: Option<(i64, i64)>,
    pending: std::collections::VecDeque<RawMessage>,
    /// A fault met while fetching, reported once the rows before it are out.
    fault: Option<BagError>,
    pub(super) bytes: u64,
}

impl SqliteSource {
    pub(super) fn open(
        path: &Path,
        file: usize,
        keep: &dyn Fn(&str) -> bool,
    ) -> Result<SqliteSource, BagError> {
        let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let conn = open(path)?;
        let topics = topic_table(path, &conn)?;
        let wanted: Vec<i64> =
            topics.iter().filter(|(_, t)| keep(&t.name)).map(|(id, _)| *id).collect();
        let ids = wanted.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",");
        Ok(SqliteSource {
            path: path.to_path_buf(),
            file,
            conn: (!wanted.is_empty()).then_some(conn),
            topics,
            ids,
            after: None,
            pending: Default::default(),
            fault: None,
            bytes,
        })
    }

    /// The next kept message in time order, None at the end, or the fault that stops the file.
    pub(super) fn next(&mut self) -> Result<Option<RawMessage>, BagError> {
        if let Some(m) = self.pending.pop_front() {
            return Ok(Some(m));
        }
        if let Some(e) = self.fault.take() {
            return Err(e);
        }
        let Some(conn) = &self.conn else { return Ok(None) };
        let (batch, fault) =
            fetch(&self.path, conn, &self.ids, self.after, &self.topics, self.file);
        if fault.is_some() || batch.is_empty() {
            self.conn = None;
        }
        self.fault = fault;
        self.after = batch.last().map(|m| {
            (
                m.log_time_ns,
                match m.at {
                    Location::Row(r) => r,
                    Location::Offset(o) => o as i64,
                },
            )
        });
        self.pending.extend(batch);
        match self.pending.pop_front() {
            Some(m) => Ok(Some(m)),
            None => self.fault.take().map_or(Ok(None), Err),
        }
    }
}

/// Up to BATCH rows after `after`, and the fault that stopped the query, if any.
fn fetch(
    path: &Path,
    conn: &Connection,
    ids: &str,
    after: Option<(i64, i64)>,
    topics: &HashMap<i64, TopicInfo>,
    file: usize,
) -> (Vec<RawMessage>, Option<BagError>) {
    let mut out = Vec::new();
    let mut last = after.map_or(0, |a| a.1);
    let (t, i) = after.unwrap_or((i64::MIN, i64::MIN));
    let sql = format!(
        "SELECT id, topic_id, timestamp, data FROM messages WHERE topic_id IN ({ids}) AND (timestamp > ?1 OR (timestamp = ?1 AND id > ?2)) ORDER BY timestamp, id LIMIT {BATCH}"
    );
    let mut stmt = match conn.prepare_cached(&sql) {
        Ok(s) => s,
        Err(e) => return (out, Some(corrupt(path, Location::Row(last), e))),
    };
    let mut rows = match stmt.query([t, i]) {
        Ok(r) => r,
        Err(e) => return (out, Some(corrupt(path, Location::Row(last), e))),
    };
    loop {
        let row = match rows.next() {
            Ok(Some(r)) => r,
            Ok(None) => return (out, None),
            Err(e) => {
                return (
                    out,
                    Some(corrupt(path, Location::Row(last), format!("after row {last}: {e}"))),
                )
            }
        };
        let get = || -> rusqlite::Result<(i64, i64, i64, Vec<u8>)> {
            Ok((row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?))
        };
        let (id, topic_id, ts, data) = match get() {
            Ok(v) => v,
            Err(e) => return (out, Some(corrupt(path, Location::Row(last + 1), e))),
        };
        last = id;
        let Some(t) = topics.get(&topic_id) else {
            let e = BagError::Corrupt {
                path: path.to_path_buf(),
                at: Location::Row(id),
                what: "message",
                reason: format!("unknown topic_id {topic_id}"),
            };
            return (out, Some(e));
        };
        out.push(RawMessage {
            topic: t.name.clone(),
            ty: t.ty.clone(),
            log_time_ns: ts,
            data,
            file,
            at: Location::Row(id),
        });
    }
}
