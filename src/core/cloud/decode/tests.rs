use super::*;
use proptest::prelude::*;

fn f(name: &str, offset: u32, dt: u8) -> FieldDesc {
    FieldDesc { name: name.into(), offset, datatype: dt, count: 1 }
}

fn xyzrgb_fields() -> Vec<FieldDesc> {
    vec![
        f("x", 0, datatype::FLOAT32),
        f("y", 4, datatype::FLOAT32),
        f("z", 8, datatype::FLOAT32),
        f("rgb", 12, datatype::FLOAT32),
    ]
}

fn pack(points: &[([f32; 3], [u8; 3])], big: bool) -> Vec<u8> {
    let mut data = Vec::new();
    for (p, c) in points {
        let rgb = ((c[0] as u32) << 16) | ((c[1] as u32) << 8) | c[2] as u32;
        for v in [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), rgb] {
            data.extend_from_slice(&if big { v.to_be_bytes() } else { v.to_le_bytes() });
        }
    }
    data
}

fn raw<'a>(fields: &'a [FieldDesc], data: &'a [u8], w: u32, h: u32, ps: u32) -> RawCloud<'a> {
    RawCloud {
        frame_id: "base_link",
        stamp_ns: 7,
        height: h,
        width: w,
        fields,
        is_bigendian: false,
        point_step: ps,
        row_step: w * ps,
        data,
    }
}

#[test]
fn decodes_organized_cloud_dropping_nan_and_keeping_pixels() {
    let nan = f32::NAN;
    let pts = [
        ([0.1, 0.2, 0.3], [255, 0, 0]),
        ([nan, nan, nan], [0, 0, 0]),
        ([1.0, 2.0, 3.0], [1, 2, 3]),
        ([f32::INFINITY, 0.0, 0.0], [9, 9, 9]),
    ];
    let data = pack(&pts, false);
    let fields = xyzrgb_fields();
    let c = decode_point_cloud(&raw(&fields, &data, 2, 2, 16)).unwrap();
    assert_eq!(c.xyz, vec![[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]]);
    assert_eq!(c.rgb, vec![[255, 0, 0], [1, 2, 3]]);
    let g = c.grid.unwrap();
    assert_eq!((g.height, g.width), (2, 2));
    assert_eq!(g.pixel, vec![0, 2]);
    assert_eq!(c.stamp_ns, 7);
}

#[test]
fn honours_big_endian_and_padding_in_point_and_row_step() {
    let pts = [([0.5, -0.5, 0.25], [10, 20, 30]), ([1.5, 2.5, 3.5], [40, 50, 60])];
    let packed = pack(&pts, true);
    // point_step 20 (4 bytes padding), row_step 48 (8 bytes row padding), 1 row of 2 points.
    let mut data = Vec::new();
    for chunk in packed.chunks(16) {
        data.extend_from_slice(chunk);
        data.extend_from_slice(&[0xAB; 4]);
    }
    data.extend_from_slice(&[0xCD; 8]);
    let fields = xyzrgb_fields();
    let r = RawCloud { is_bigendian: true, row_step: 48, ..raw(&fields, &data, 2, 1, 20) };
    let c = decode_point_cloud(&r).unwrap();
    assert_eq!(c.xyz, vec![[0.5, -0.5, 0.25], [1.5, 2.5, 3.5]]);
    assert_eq!(c.rgb, vec![[10, 20, 30], [40, 50, 60]]);
    assert!(c.grid.is_none(), "height 1 is unorganized");
}

#[test]
fn float64_xyz_and_separate_rgb_bytes() {
    let fields = vec![
        f("x", 0, datatype::FLOAT64),
        f("y", 8, datatype::FLOAT64),
        f("z", 16, datatype::FLOAT64),
        f("r", 24, datatype::UINT8),
        f("g", 25, datatype::UINT8),
        f("b", 26, datatype::UINT8),
    ];
    let mut data = Vec::new();
    for v in [1.25f64, -2.0, 0.125] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    data.extend_from_slice(&[7, 8, 9, 0]);
    let c = decode_point_cloud(&raw(&fields, &data, 1, 1, 28)).unwrap();
    assert_eq!(c.xyz, vec![[1.25, -2.0, 0.125]]);
    assert_eq!(c.rgb, vec![[7, 8, 9]]);
}

#[test]
fn fields_found_by_name_not_position() {
    // z first, then rgba, then x, y: offsets decide, not order.
    let fields = vec![
        f("z", 0, datatype::FLOAT32),
        f("rgba", 4, datatype::UINT32),
        f("x", 8, datatype::FLOAT32),
        f("y", 12, datatype::FLOAT32),
    ];
    let mut data = Vec::new();
    for v in [3.0f32.to_bits(), 0x00112233, 1.0f32.to_bits(), 2.0f32.to_bits()] {
        data.extend_from_slice(&v.to_le_bytes());
    }
    let c = decode_point_cloud(&raw(&fields, &data, 1, 1, 16)).unwrap();
    assert_eq!(c.xyz, vec![[1.0, 2.0, 3.0]]);
    assert_eq!(c.rgb, vec![[0x11, 0x22, 0x33]]);
}

#[test]
fn precise_errors() {
    let fields = xyzrgb_fields();
    let data = pack(&[([0.0, 0.0, 0.0], [0, 0, 0]); 4], false);
    let no_frame = RawCloud { frame_id: "/", ..raw(&fields, &data, 2, 2, 16) };
    assert_eq!(decode_point_cloud(&no_frame), Err(CloudError::NoFrame));
    let ros1 =
        decode_point_cloud(&RawCloud { frame_id: "/camera_link", ..raw(&fields, &data, 2, 2, 16) });
    assert_eq!(ros1.map(|c| c.frame_id), Ok("camera_link".to_string()));
    assert!(matches!(
        decode_point_cloud(&raw(&fields, &data, 0, 2, 16)),
        Err(CloudError::Empty { .. })
    ));
    assert_eq!(
        decode_point_cloud(&raw(&fields[1..], &data, 2, 2, 16)),
        Err(CloudError::MissingField("x"))
    );
    assert_eq!(
        decode_point_cloud(&raw(&fields, &data[..60], 2, 2, 16)),
        Err(CloudError::Truncated { got: 60, needed: 64, row_step: 32, height: 2 })
    );
    // point_step too small for the rgb field at offset 12.
    assert!(matches!(
        decode_point_cloud(&raw(&fields, &data, 2, 2, 12)),
        Err(CloudError::FieldOutsidePoint { .. })
    ));
    let int_x = vec![
        f("x", 0, datatype::INT16),
        f("y", 4, datatype::FLOAT32),
        f("z", 8, datatype::FLOAT32),
    ];
    assert!(matches!(
        decode_point_cloud(&raw(&int_x, &data, 2, 2, 16)),
        Err(CloudError::UnsupportedDatatype { .. })
    ));
    let nan = pack(&[([f32::NAN, 0.0, 0.0], [0, 0, 0]); 4], false);
    assert_eq!(
        decode_point_cloud(&raw(&fields, &nan, 2, 2, 16)),
        Err(CloudError::NoFinitePoints { total: 4 })
    );
    let r = RawCloud { row_step: 16, ..raw(&fields, &data, 2, 2, 16) };
    assert!(matches!(decode_point_cloud(&r), Err(CloudError::RowStepTooSmall { .. })));
    assert_eq!(decode_point_cloud(&raw(&fields, &data, 2, 2, 0)), Err(CloudError::ZeroPointStep));
}

fn arb_field() -> impl Strategy<Value = FieldDesc> {
    (
        prop::sample::select(vec!["x", "y", "z", "rgb", "rgba", "r", "g", "b", "intensity"]),
        0u32..64,
        0u8..10,
        0u32..3,
    )
        .prop_map(|(n, o, d, c)| FieldDesc {
            name: n.to_string(),
            offset: o,
            datatype: d,
            count: c,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]
    /// Arbitrary headers and bytes never panic; a successful decode only holds finite points.
    #[test]
    fn no_panic_on_arbitrary_input(
        fields in prop::collection::vec(arb_field(), 0..8),
        data in prop::collection::vec(any::<u8>(), 0..512),
        w in 0u32..20, h in 0u32..6, ps in 0u32..40, extra_row in 0u32..16, big in any::<bool>(),
    ) {
        let r = RawCloud { frame_id: "base_link", stamp_ns: 0, height: h, width: w, fields: &fields, is_bigendian: big, point_step: ps, row_step: w.saturating_mul(ps).saturating_add(extra_row), data: &data };
        if let Ok(c) = decode_point_cloud(&r) {
            prop_assert!(c.xyz.iter().flatten().all(|v| v.is_finite()));
            prop_assert_eq!(c.xyz.len(), c.rgb.len());
            prop_assert!(c.len() as u64 <= w as u64 * h as u64);
        }
    }

    /// Huge dimensions with little data are rejected, not allocated.
    #[test]
    fn huge_header_small_data(w in 1u32..u32::MAX, h in 1u32..u32::MAX) {
        let fields = xyzrgb_fields();
        let data = [0u8; 64];
        let r = RawCloud { frame_id: "base_link", stamp_ns: 0, height: h, width: w, fields: &fields, is_bigendian: false, point_step: 16, row_step: w.saturating_mul(16), data: &data };
        let res = decode_point_cloud(&r);
        if (w as u64) * (h as u64) > 4 { prop_assert!(res.is_err()); }
    }
}

proptest! {
    /// Decoding straight into bins gives exactly the points binning the decoded cloud gives:
    /// invalid pixels, ragged edge blocks, ties in range, padding in row_step.
    #[test]
    fn binned_decoding_equals_binning_the_decoded_cloud(
        w in 2usize..23,
        h in 2usize..17,
        k in 1usize..6,
        seed in any::<u64>(),
        pad in 0u32..3,
    ) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let pts: Vec<([f32; 3], [u8; 3])> = (0..w * h)
            .map(|_| {
                let p = if rng.random_bool(0.2) {
                    [f32::NAN, 0.0, 0.0]
                } else {
                    // Coarse values: equal ranges happen.
                    [0, 1, 2].map(|_| rng.random_range(-3i32..4) as f32 * 0.25)
                };
                (p, [rng.random(), rng.random(), rng.random()])
            })
            .collect();
        let fields = xyzrgb_fields();
        let ps = 16 + 4 * pad;
        let mut data = Vec::new();
        for (i, chunk) in pack(&pts, false).chunks(16).enumerate() {
            data.extend_from_slice(chunk);
            data.extend(std::iter::repeat_n(0xAB, 4 * pad as usize));
            if (i + 1) % w == 0 {
                data.extend_from_slice(&[0xCD; 8]); // row padding
            }
        }
        let r = RawCloud { row_step: w as u32 * ps + 8, ..raw(&fields, &data, w as u32, h as u32, ps) };
        let reduction = crate::core::cloud::CloudReduction { max_width: w.div_ceil(k).max(1), voxel_m: 0.0 };
        let k = reduction.bin_factor(w);
        match (decode_point_cloud(&r), decode_point_cloud_binned(&r, k)) {
            (Ok(full), Ok(binned)) => prop_assert_eq!(reduction.apply(full), binned),
            (Err(a), Err(b)) => prop_assert_eq!(a, b),
            (a, b) => prop_assert!(false, "{:?} vs {:?}", a.map(|c| c.len()), b.map(|c| c.len())),
        }
    }
}

/// A cloud large enough to be binned on several threads gives the same points too.
#[test]
fn binned_decoding_of_a_large_cloud_equals_binning_the_decoded_cloud() {
    use rand::{Rng, SeedableRng};
    let (w, h) = (301usize, 229usize);
    assert!(w * h >= super::PARALLEL_MIN_POINTS);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let pts: Vec<([f32; 3], [u8; 3])> = (0..w * h)
        .map(|_| {
            let p = if rng.random_bool(0.1) {
                [f32::NAN; 3]
            } else {
                [0, 1, 2].map(|_| rng.random_range(-4i32..5) as f32 * 0.125)
            };
            (p, [rng.random(), rng.random(), rng.random()])
        })
        .collect();
    let fields = xyzrgb_fields();
    let data = pack(&pts, false);
    let r = raw(&fields, &data, w as u32, h as u32, 16);
    for max_width in [128, 64, 37] {
        let reduction = crate::core::cloud::CloudReduction { max_width, voxel_m: 0.0 };
        let k = reduction.bin_factor(w);
        let binned = decode_point_cloud_binned(&r, k).unwrap();
        assert_eq!(reduction.apply(decode_point_cloud(&r).unwrap()), binned, "k = {k}");
    }
}
