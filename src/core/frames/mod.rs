//! Coordinate frames: the transform tree (`/tf`, `/tf_static` as plain data) and moving a cloud
//! into the base frame. One place owns the convention: a transform named `a_from_b` maps
//! points in frame `b` to frame `a`; tf's `parent -> child` transform is `parent_from_child`.

pub mod buffer;

pub use buffer::{TfBuffer, TfError, LATEST};

use nalgebra::Isometry3;

/// Where transforms come from: a [`TfBuffer`], or one behind a lock that a DDS thread fills
/// (each lookup holds it only for the lookup).
pub trait TransformLookup {
    /// `target_from_source` at `stamp_ns` ([`LATEST`]: the newest).
    fn lookup(
        &self,
        target_frame: &str,
        source_frame: &str,
        stamp_ns: i64,
    ) -> Result<Isometry3<f64>, TfError>;
}

impl TransformLookup for TfBuffer {
    fn lookup(&self, target: &str, source: &str, stamp_ns: i64) -> Result<Isometry3<f64>, TfError> {
        TfBuffer::lookup(self, target, source, stamp_ns)
    }
}

impl TransformLookup for std::sync::Mutex<TfBuffer> {
    fn lookup(&self, target: &str, source: &str, stamp_ns: i64) -> Result<Isometry3<f64>, TfError> {
        // A poisoned lock only means a writer panicked mid-insert; the edges stay usable.
        self.lock().unwrap_or_else(|e| e.into_inner()).lookup(target, source, stamp_ns)
    }
}
