//! `cargo bench --bench cloud_input [-- WIDTH HEIGHT]`: a camera's PointCloud2 to the cloud the
//! policy sees (default 640×576, the Azure Kinect NFOV size, binned to `cloud.max_width` 128:
//! k = 5), medians of 15 runs, side by side in one run:
//!
//! - `decode`: the full-resolution decode alone;
//! - `decode, then bin`: the full-resolution cloud decoded, then binned;
//! - `binned decode`: straight into the bins (what the node, `replay` and `extract` run).
//!
//! The cloud: x, y, z, packed rgb float32 (16-byte points, as the sim and most drivers), a
//! tilted plane with 5% invalid pixels.

mod common;

use pdfactor::core::cloud::{
    datatype, decode_point_cloud, decode_point_cloud_binned, CloudReduction, FieldDesc, RawCloud,
};

use common::med;

fn main() {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (w, h) = (args.first().copied().unwrap_or(640), args.get(1).copied().unwrap_or(576));
    let field = |name: &str, offset| FieldDesc {
        name: name.into(),
        offset,
        datatype: datatype::FLOAT32,
        count: 1,
    };
    let fields = vec![field("x", 0), field("y", 4), field("z", 8), field("rgb", 12)];
    let mut data = Vec::with_capacity(w * h * 16);
    for r in 0..h {
        for c in 0..w {
            let invalid = (r * 31 + c * 17) % 20 == 0;
            let (x, y) = ((c as f32 - w as f32 / 2.0) * 0.002, (r as f32 - h as f32 / 2.0) * 0.002);
            let z = if invalid { f32::NAN } else { 1.0 + 0.3 * y + 0.001 * ((r * c) % 7) as f32 };
            let rgb = f32::from_bits(((r % 256) << 16 | (c % 256) << 8 | 128) as u32);
            for v in [x, y, z, rgb] {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    let raw = RawCloud {
        frame_id: "camera_color_optical_frame",
        stamp_ns: 0,
        height: h as u32,
        width: w as u32,
        fields: &fields,
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * w as u32,
        data: &data,
    };
    let reduction = CloudReduction { max_width: 128, voxel_m: 0.005 };
    let k = reduction.bin_factor(w);
    let full = decode_point_cloud(&raw).expect("decode");
    let binned = decode_point_cloud_binned(&raw, k).expect("binned decode");
    assert_eq!(reduction.apply(full.clone()), binned, "the two paths differ");
    let decode = med(|| {
        std::hint::black_box(decode_point_cloud(&raw).expect("decode"));
    });
    let two_pass = med(|| {
        std::hint::black_box(reduction.apply(decode_point_cloud(&raw).expect("decode")));
    });
    let fused = med(|| {
        std::hint::black_box(decode_point_cloud_binned(&raw, k).expect("binned decode"));
    });
    println!("{w}×{h} ({} valid points) binned by {k} to {} points:", full.len(), binned.len());
    println!("  decode           {decode:7.2} ms");
    println!("  decode, then bin {two_pass:7.2} ms");
    println!("  binned decode    {fused:7.2} ms  ({:.1}× the two passes)", two_pass / fused);
}
