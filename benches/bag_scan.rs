//! Bag scan speed: writes a bag of synthetic organized clouds (640×480, xyz + rgb float32,
//! ~4.9 MB each; PDFACTOR_BENCH_BAG_MB, default 1024 MB) with the crate's MCAP writer into a
//! temporary directory (TMPDIR, e.g. /tmp), then times
//! - `Bag::stream` over every message (record walk + copy of each payload),
//! - the same plus CDR decoding of each PointCloud2,
//!
//! and prints MB/s. The file was just written, so it is read from the page cache unless memory
//! is short: the figure is the reader's own ceiling; a cold disk caps it lower. The bag is
//! deleted at the end. `cargo bench --bench bag_scan` (PDFACTOR_BENCH_ZSTD=1: zstd chunks).

use std::time::Instant;

use pdfactor::adapters::bag::{Bag, BagWriter};
use pdfactor::msgs::{Header, PointCloud2, PointField, Time};

fn cloud(i: u64, w: u32, h: u32) -> PointCloud2 {
    let n = (w * h) as usize;
    let mut data = Vec::with_capacity(n * 16);
    let mut s = 0x9E3779B97F4A7C15u64 ^ i;
    for k in 0..n {
        // xyz: a noisy plane (like a table seen from above), rgb: packed noise.
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let x = 0.2 + (k % w as usize) as f32 / w as f32 * 0.8;
        let y = -0.5 + (k / w as usize) as f32 / h as f32;
        let z = (s & 0xffff) as f32 / 65535.0 * 0.01;
        for v in [x, y, z] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&((s >> 32) as u32 & 0x00ff_ffff).to_le_bytes());
    }
    let f = |name: &str, offset| PointField { name: name.into(), offset, datatype: 7, count: 1 };
    PointCloud2 {
        header: Header {
            stamp: Time::from_nanos(i as i64 * 200_000_000),
            frame_id: "base_link".into(),
        },
        height: h,
        width: w,
        fields: vec![f("x", 0), f("y", 4), f("z", 8), f("rgb", 12)],
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * w,
        data,
        is_dense: true,
    }
}

fn main() {
    let mb: u64 =
        std::env::var("PDFACTOR_BENCH_BAG_MB").ok().and_then(|s| s.parse().ok()).unwrap_or(1024);
    let zstd = std::env::var_os("PDFACTOR_BENCH_ZSTD").is_some();
    let tmp = tempfile::tempdir().expect("temporary directory");
    let dir = tmp.path().join("clouds");
    let (w, h) = (640, 480);
    let per = (w * h * 16) as u64;
    let n = (mb * 1_000_000).div_ceil(per);
    let t = Instant::now();
    let mut bw =
        BagWriter::create_with(&dir, zstd.then_some(mcap::Compression::Zstd)).expect("bag writer");
    let topic = bw.add_topic::<PointCloud2>("/points").expect("topic");
    for i in 0..n {
        let c = cloud(i, w, h);
        bw.write(topic, c.header.stamp.to_nanos() + 1_700_000_000_000_000_000, &c).expect("write");
    }
    bw.finish().expect("finish");
    let write_s = t.elapsed().as_secs_f64();
    let bytes: u64 = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.len())
        .sum();
    let mbs = |s: f64| bytes as f64 / 1e6 / s;
    println!(
        "bag: {n} clouds, {:.0} MB on disk ({}), written in {write_s:.2} s ({:.0} MB/s)",
        bytes as f64 / 1e6,
        if zstd { "zstd chunks" } else { "uncompressed chunks" },
        mbs(write_s)
    );

    let bag = Bag::open(&dir).expect("open");
    let t = Instant::now();
    let (mut count, mut payload) = (0u64, 0u64);
    for m in bag.stream(None) {
        let m = m.expect("message");
        count += 1;
        payload += m.data.len() as u64;
    }
    let scan_s = t.elapsed().as_secs_f64();
    assert_eq!(count, n);
    println!("scan (stream, every payload copied): {count} messages, {:.0} MB of payload in {scan_s:.2} s: {:.0} MB/s", payload as f64 / 1e6, mbs(scan_s));

    let t = Instant::now();
    let mut points = 0u64;
    for m in bag.stream(Some(&["/points"])) {
        let c: PointCloud2 = m.expect("message").decode(&bag).expect("decode");
        points += (c.width * c.height) as u64;
    }
    let dec_s = t.elapsed().as_secs_f64();
    println!(
        "scan + CDR decode of PointCloud2: {points} points in {dec_s:.2} s: {:.0} MB/s",
        mbs(dec_s)
    );
    drop(tmp);
}
