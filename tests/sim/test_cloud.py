"""PointCloud2 packing (PCL layout) and the Kinect-like noise model."""
import numpy as np

from sim import cloud as C


def test_pack_layout_and_rgb_bits():
    xyz = np.array([[[0.1, -0.2, 0.3], [np.nan, 0.0, 0.0]]], dtype=np.float32)
    rgb = np.array([[[255, 128, 1], [9, 9, 9]]], dtype=np.uint8)
    data = C.pack_points(xyz, rgb)
    assert len(data) == 2 * C.POINT_STEP
    words = np.frombuffer(data, dtype="<u4").reshape(2, 8)
    f = np.frombuffer(data, dtype="<f4").reshape(2, 8)
    np.testing.assert_allclose(f[0, :3], [0.1, -0.2, 0.3], rtol=1e-7)
    assert words[0, 4] == 0x00FF8001  # rgb at byte 16: 0x00RRGGBB
    assert np.isnan(f[1, :3]).all() and words[1, 4] == 0  # invalid point: NaN xyz, no colour
    xyz2, rgb2 = C.unpack_points(data, 1, 2)
    np.testing.assert_array_equal(rgb2[0, 0], [255, 128, 1])


def test_noise_model_statistics():
    rng = np.random.default_rng(0)
    depth = np.full((200, 200), 1.0, dtype=np.float32)
    depth[:, 100:] = 2.0  # an edge
    n = C.DepthNoise(enabled=True, dropout=0.02, edge_dropout=1.0)
    d = n.apply(depth, rng)
    left = d[:, :99][np.isfinite(d[:, :99])] - 1.0
    expected = n.base + n.quad * 0.6**2
    assert abs(np.std(left) - expected) < 0.2 * expected
    assert abs(np.mean(left)) < 3e-4
    assert 0.01 < np.isnan(d[:, :98]).mean() < 0.03
    assert np.isnan(d[:, 99:101]).all()  # edge pixels dropped
    off = C.DepthNoise(enabled=False).apply(depth, rng)
    np.testing.assert_array_equal(off, depth)
