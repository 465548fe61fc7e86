//! sqlite3 storage (.db3): tables `topics(id, name, type, serialization_format, …)` and
//! `messages(id, topic_id, timestamp, data)`. Faults name the `messages.id` row reached.

use std::collections::HashMap;
use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use super::{BagError, Location, RawMessage, TopicInfo};

fn open(path: &Path) -> Result<Connection, BagError> {
    if !path.is_file() {
        return Err(BagError::Io {
            path: path.to_path_buf(),
            reason: "no such file".into(),
        });
    }
    Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX).map_err(|e| BagError::Io {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

fn corrupt(path: &Path, at: Location, e: impl ToString) -> BagError {
    let reason = e.to_string();
    if reason.contains("malformed") || reason.contains("not a database") || reason.contains("short read") {
        BagError::Truncated {
            path: path.to_path_buf(),
            at,
            reason,
        }
    } else {
        BagError::Corrupt {
            path: path.to_path_buf(),
            at,
            what: "database",
            reason,
        }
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

pub(super) fn read(path: &Path, file: usize, keep: &dyn Fn(&str) -> bool, out: &mut Vec<RawMessage>) -> Result<u64, (u64, BagError)> {
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let fail = |e: BagError| (bytes, e);
    let conn = open(path).map_err(fail)?;
    let topics = topic_table(path, &conn).map_err(fail)?;
    let wanted: Vec<i64> = topics.iter().filter(|(_, t)| keep(&t.name)).map(|(id, _)| *id).collect();
    if wanted.is_empty() {
        return Ok(bytes);
    }
    let ids = wanted.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(",");
    // Row order (insertion order = time order for recorders); the caller sorts by time.
    let sql = format!("SELECT id, topic_id, timestamp, data FROM messages WHERE topic_id IN ({ids}) ORDER BY id");
    let mut last = 0i64;
    let mut stmt = conn.prepare(&sql).map_err(|e| fail(corrupt(path, Location::Row(last), e)))?;
    let mut rows = stmt.query([]).map_err(|e| fail(corrupt(path, Location::Row(last), e)))?;
    loop {
        let row = match rows.next() {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(e) => return Err(fail(corrupt(path, Location::Row(last), format!("after row {last}: {e}")))),
        };
        let get = || -> rusqlite::Result<(i64, i64, i64, Vec<u8>)> { Ok((row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?)) };
        let (id, topic_id, ts, data) = get().map_err(|e| fail(corrupt(path, Location::Row(last + 1), e)))?;
        last = id;
        let Some(t) = topics.get(&topic_id) else {
            return Err(fail(BagError::Corrupt {
                path: path.to_path_buf(),
                at: Location::Row(id),
                what: "message",
                reason: format!("unknown topic_id {topic_id}"),
            }));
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
    Ok(bytes)
}
