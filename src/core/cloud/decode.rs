//! `sensor_msgs/PointCloud2` payload → [`PointCloud`], trusting nothing in the header.
//!
//! Fields are found by name and offset; xyz may be FLOAT32 or FLOAT64; colour may be a packed
//! `rgb`/`rgba` FLOAT32 (PCL's packing: the float's bits are `0x00RRGGBB`) or UINT32, or separate
//! `r`, `g`, `b` UINT8 fields. Any point_step/row_step is honoured, as is the big-endian flag.
//! Non-finite points are dropped whatever `is_dense` says.

use thiserror::Error;

use super::{Grid, PointCloud};

/// PointField datatypes (sensor_msgs/PointField constants).
pub mod datatype {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// One `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldDesc {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// The parts of a `sensor_msgs/PointCloud2` the decoder reads, without ROS types.
#[derive(Debug, Clone, Copy)]
pub struct RawCloud<'a> {
    pub frame_id: &'a str,
    pub stamp_ns: i64,
    pub height: u32,
    pub width: u32,
    pub fields: &'a [FieldDesc],
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
}

#[derive(Debug, Error, Clone, PartialEq)]
pub enum CloudError {
    #[error("cloud has an empty frame_id: the frame it is expressed in is unknown")]
    NoFrame,
    #[error("empty cloud (width {width} x height {height})")]
    Empty { width: u32, height: u32 },
    #[error("cloud has no '{0}' field")]
    MissingField(&'static str),
    #[error("field '{name}' has unsupported datatype {datatype} (x/y/z need FLOAT32 or FLOAT64; rgb/rgba FLOAT32 or UINT32; r/g/b UINT8)")]
    UnsupportedDatatype { name: String, datatype: u8 },
    #[error(
        "field '{name}' (offset {offset}, {size} bytes) does not fit in point_step {point_step}"
    )]
    FieldOutsidePoint { name: String, offset: u32, size: usize, point_step: u32 },
    #[error("point_step is 0")]
    ZeroPointStep,
    #[error("row_step {row_step} is smaller than width {width} x point_step {point_step}")]
    RowStepTooSmall { row_step: u32, width: u32, point_step: u32 },
    #[error("data holds {got} bytes but row_step {row_step} x height {height} needs {needed}")]
    Truncated { got: usize, needed: u64, row_step: u32, height: u32 },
    #[error("no finite point in the cloud ({total} points, all NaN/inf)")]
    NoFinitePoints { total: u64 },
}

#[derive(Clone, Copy)]
enum Scalar {
    F32(usize),
    F64(usize),
}

#[derive(Clone, Copy)]
enum Color {
    None,
    Packed(usize),
    Separate(usize, usize, usize),
}

fn find<'a>(fields: &'a [FieldDesc], name: &str) -> Option<&'a FieldDesc> {
    fields.iter().find(|f| f.name == name && f.count >= 1)
}

fn check_fits(f: &FieldDesc, size: usize, point_step: u32) -> Result<usize, CloudError> {
    let end = f.offset as u64 + size as u64;
    if end > point_step as u64 {
        return Err(CloudError::FieldOutsidePoint {
            name: f.name.clone(),
            offset: f.offset,
            size,
            point_step,
        });
    }
    Ok(f.offset as usize)
}

fn coord(fields: &[FieldDesc], name: &'static str, point_step: u32) -> Result<Scalar, CloudError> {
    let f = find(fields, name).ok_or(CloudError::MissingField(name))?;
    match f.datatype {
        datatype::FLOAT32 => Ok(Scalar::F32(check_fits(f, 4, point_step)?)),
        datatype::FLOAT64 => Ok(Scalar::F64(check_fits(f, 8, point_step)?)),
        dt => Err(CloudError::UnsupportedDatatype { name: f.name.clone(), datatype: dt }),
    }
}

fn color(fields: &[FieldDesc], point_step: u32) -> Result<Color, CloudError> {
    if let Some(f) = find(fields, "rgb").or_else(|| find(fields, "rgba")) {
        return match f.datatype {
            datatype::FLOAT32 | datatype::UINT32 => {
                Ok(Color::Packed(check_fits(f, 4, point_step)?))
            }
            dt => Err(CloudError::UnsupportedDatatype { name: f.name.clone(), datatype: dt }),
        };
    }
    match (find(fields, "r"), find(fields, "g"), find(fields, "b")) {
        (Some(r), Some(g), Some(b)) => {
            for f in [r, g, b] {
                if f.datatype != datatype::UINT8 {
                    return Err(CloudError::UnsupportedDatatype {
                        name: f.name.clone(),
                        datatype: f.datatype,
                    });
                }
            }
            Ok(Color::Separate(
                check_fits(r, 1, point_step)?,
                check_fits(g, 1, point_step)?,
                check_fits(b, 1, point_step)?,
            ))
        }
        _ => Ok(Color::None),
    }
}

#[inline]
fn read_u32(p: &[u8], off: usize, big: bool) -> u32 {
    let b = [p[off], p[off + 1], p[off + 2], p[off + 3]];
    if big {
        u32::from_be_bytes(b)
    } else {
        u32::from_le_bytes(b)
    }
}

#[inline]
fn read_scalar(p: &[u8], s: Scalar, big: bool) -> f64 {
    match s {
        Scalar::F32(off) => f32::from_bits(read_u32(p, off, big)) as f64,
        Scalar::F64(off) => {
            let mut b = [0u8; 8];
            b.copy_from_slice(&p[off..off + 8]);
            if big {
                f64::from_be_bytes(b)
            } else {
                f64::from_le_bytes(b)
            }
        }
    }
}

/// Strips one leading '/', which ROS 1 tools still write.
pub fn canonical_frame(frame: &str) -> &str {
    frame.strip_prefix('/').unwrap_or(frame)
}

/// A validated cloud layout: where each field is, how rows and points are laid out.
struct Layout {
    x: Scalar,
    y: Scalar,
    z: Scalar,
    col: Color,
    width: usize,
    height: usize,
    point_step: usize,
    row_step: usize,
    big: bool,
    /// Offsets of x, y, z when all three are little-endian FLOAT32 (the common layout; read
    /// without dispatch).
    f32_le: Option<[usize; 3]>,
}

impl Layout {
    fn check(raw: &RawCloud<'_>) -> Result<Self, CloudError> {
        if canonical_frame(raw.frame_id).is_empty() {
            return Err(CloudError::NoFrame);
        }
        if raw.width == 0 || raw.height == 0 {
            return Err(CloudError::Empty { width: raw.width, height: raw.height });
        }
        if raw.point_step == 0 {
            return Err(CloudError::ZeroPointStep);
        }
        let x = coord(raw.fields, "x", raw.point_step)?;
        let y = coord(raw.fields, "y", raw.point_step)?;
        let z = coord(raw.fields, "z", raw.point_step)?;
        let col = color(raw.fields, raw.point_step)?;

        let min_row = raw.width as u64 * raw.point_step as u64;
        if (raw.row_step as u64) < min_row {
            return Err(CloudError::RowStepTooSmall {
                row_step: raw.row_step,
                width: raw.width,
                point_step: raw.point_step,
            });
        }
        // The last row only needs width*point_step bytes, but REP/rclpy always send
        // row_step*height: demanding the full size catches truncation early and precisely.
        let needed = raw.row_step as u64 * raw.height as u64;
        if (raw.data.len() as u64) < needed {
            return Err(CloudError::Truncated {
                got: raw.data.len(),
                needed,
                row_step: raw.row_step,
                height: raw.height,
            });
        }
        Ok(Self {
            x,
            y,
            z,
            col,
            width: raw.width as usize,
            height: raw.height as usize,
            point_step: raw.point_step as usize,
            row_step: raw.row_step as usize,
            big: raw.is_bigendian,
            f32_le: match (x, y, z, raw.is_bigendian) {
                (Scalar::F32(a), Scalar::F32(b), Scalar::F32(c), false) => Some([a, b, c]),
                _ => None,
            },
        })
    }

    /// The point starting at byte `start` if finite (cast to f32 first: a finite f64 beyond
    /// f32's range becomes inf and is dropped too).
    #[inline]
    fn xyz_at(&self, data: &[u8], start: usize) -> Option<[f32; 3]> {
        let p = &data[start..start + self.point_step];
        if let Some(offsets) = self.f32_le {
            let xyz = offsets.map(|o| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]));
            return xyz.iter().all(|v| v.is_finite()).then_some(xyz);
        }
        let big = self.big;
        let xyz = [
            read_scalar(p, self.x, big) as f32,
            read_scalar(p, self.y, big) as f32,
            read_scalar(p, self.z, big) as f32,
        ];
        xyz.iter().all(|v| v.is_finite()).then_some(xyz)
    }

    /// The colour of the point starting at byte `start` (black without a colour field).
    #[inline]
    fn rgb_at(&self, data: &[u8], start: usize) -> [u8; 3] {
        let p = &data[start..start + self.point_step];
        match self.col {
            Color::None => [0, 0, 0],
            Color::Packed(off) => {
                let v = read_u32(p, off, self.big);
                [((v >> 16) & 0xff) as u8, ((v >> 8) & 0xff) as u8, (v & 0xff) as u8]
            }
            Color::Separate(r, g, b) => [p[r], p[g], p[b]],
        }
    }

    /// Byte offset of the point at (row, col).
    #[inline]
    fn start(&self, row: usize, col: usize) -> usize {
        row * self.row_step + col * self.point_step
    }
}

fn finish(
    raw: &RawCloud<'_>,
    xyz: Vec<[f32; 3]>,
    rgb: Vec<[u8; 3]>,
    grid: Option<Grid>,
    total: usize,
) -> Result<PointCloud, CloudError> {
    if xyz.is_empty() {
        return Err(CloudError::NoFinitePoints { total: total as u64 });
    }
    Ok(PointCloud {
        xyz,
        rgb,
        grid,
        frame_id: canonical_frame(raw.frame_id).to_string(),
        stamp_ns: raw.stamp_ns,
    })
}

/// Decodes and validates a cloud, in its own frame (one leading '/' of the frame_id dropped).
pub fn decode_point_cloud(raw: &RawCloud<'_>) -> Result<PointCloud, CloudError> {
    let l = Layout::check(raw)?;
    let (w, h) = (l.width, l.height);
    let organized = h > 1;
    let total = w * h;
    let mut xyz = Vec::with_capacity(total);
    let mut rgb = Vec::with_capacity(total);
    let mut pixel = if organized { Vec::with_capacity(total) } else { Vec::new() };
    for row in 0..h {
        for col in 0..w {
            let start = l.start(row, col);
            if let Some(p) = l.xyz_at(raw.data, start) {
                xyz.push(p);
                rgb.push(l.rgb_at(raw.data, start));
                if organized {
                    pixel.push((row * w + col) as u32);
                }
            }
        }
    }
    finish(raw, xyz, rgb, organized.then(|| Grid::single(h, w, pixel)), total)
}

/// An organized cloud decoded straight into `k × k` bins (`CloudReduction`'s binning: per block
/// the finite point of median range from the frame's origin, with its colour), without
/// materialising the full-resolution cloud. The same points as binning
/// [`decode_point_cloud`]'s cloud; `k` of 1, or an unorganized cloud, decodes as it does.
pub fn decode_point_cloud_binned(raw: &RawCloud<'_>, k: usize) -> Result<PointCloud, CloudError> {
    if k <= 1 || raw.height <= 1 {
        return decode_point_cloud(raw);
    }
    let l = Layout::check(raw)?;
    let (w, h) = (l.width, l.height);
    let (bh, bw) = (h.div_ceil(k), w.div_ceil(k));
    let mut xyz = Vec::with_capacity(bh * bw);
    let mut rgb = Vec::with_capacity(bh * bw);
    let mut pixel = Vec::with_capacity(bh * bw);
    // Bands of k rows, each read row by row (sequential memory) into its blocks; large clouds
    // split the bands over rayon's threads. The bands are put together in order.
    let bands_per_task = if w * h >= PARALLEL_MIN_POINTS { bh.div_ceil(64).max(1) } else { bh };
    let parts: Vec<BinnedBands> = {
        use rayon::prelude::*;
        (0..bh)
            .step_by(bands_per_task)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|br0| bin_bands(&l, raw.data, k, br0..(br0 + bands_per_task).min(bh)))
            .collect()
    };
    for part in parts {
        xyz.extend_from_slice(&part.xyz);
        rgb.extend_from_slice(&part.rgb);
        pixel.extend_from_slice(&part.pixel);
    }
    finish(raw, xyz, rgb, Some(Grid::single(bh, bw, pixel)), w * h)
}

/// Clouds of at least this many pixels are binned on several threads.
const PARALLEL_MIN_POINTS: usize = 1 << 16;

/// The binned points of some bands of k rows.
#[derive(Default)]
struct BinnedBands {
    xyz: Vec<[f32; 3]>,
    rgb: Vec<[u8; 3]>,
    pixel: Vec<u32>,
}

/// Bins the bands `bands` (of k rows each): every block collects its finite points (xyz, byte
/// offset) in row-major order, the order binning the decoded cloud sees them in, and keeps the
/// one of median range.
fn bin_bands(l: &Layout, data: &[u8], k: usize, bands: std::ops::Range<usize>) -> BinnedBands {
    let (w, h) = (l.width, l.height);
    let bw = w.div_ceil(k);
    let kk = k * k;
    let mut out = BinnedBands::default();
    let mut band: Vec<([f32; 3], usize)> = vec![([0.0; 3], 0); bw * kk];
    let mut counts = vec![0usize; bw];
    let mut members: Vec<(f32, u32)> = Vec::with_capacity(kk);
    for br in bands {
        counts.fill(0);
        for row in br * k..((br + 1) * k).min(h) {
            for col in 0..w {
                let start = l.start(row, col);
                if let Some(p) = l.xyz_at(data, start) {
                    let bc = col / k;
                    band[bc * kk + counts[bc]] = (p, start);
                    counts[bc] += 1;
                }
            }
        }
        for (bc, &n) in counts.iter().enumerate() {
            if n == 0 {
                continue;
            }
            let block = &band[bc * kk..bc * kk + n];
            members.clear();
            members.extend(
                block.iter().enumerate().map(|(i, (p, _))| (super::reduce::range2(p), i as u32)),
            );
            let i = super::reduce::median_range(&mut members);
            let (p, start) = block[i as usize];
            out.xyz.push(p);
            out.rgb.push(l.rgb_at(data, start));
            out.pixel.push((br * bw + bc) as u32);
        }
    }
    out
}

#[cfg(test)]
mod tests;
