#!/usr/bin/env python3
"""Independent numpy (float64) implementation of the PDFactor forward pass, written from the
contract in src/core/model/weights.rs and src/core/model/network.rs (module docs), not from the Rust
code. Used by the Rust test `model::reference::numpy_reference_agrees` and as a template for
the PyTorch trainer.

usage: numpy_forward.py WEIGHTS.safetensors INPUTS.safetensors OUTPUTS.safetensors

INPUTS holds xyz_norm [N,3], rgb [N,3] (0..255), pixel [N] (organized pixel index, or absent),
lang [n,L], proprio [10], x_t [K,9], and metadata grid_h, grid_w, t.
OUTPUTS receives field_hw, field_dh, field_wd, eps [K,9], open_logit [K], collision_logit [K].
"""
import json
import math
import struct
import sys

import numpy as np

_erf = np.vectorize(math.erf)


def load_st(path):
    b = open(path, "rb").read()
    n = struct.unpack("<Q", b[:8])[0]
    hdr = json.loads(b[8 : 8 + n])
    meta = hdr.pop("__metadata__", {}) or {}
    data = b[8 + n :]
    out = {}
    for k, v in hdr.items():
        assert v["dtype"] == "F32", (k, v["dtype"])
        s, e = v["data_offsets"]
        out[k] = np.frombuffer(data[s:e], dtype="<f4").reshape(v["shape"]).astype(np.float64)
    return out, meta


def save_st(path, tensors):
    hdr, blobs, off = {}, [], 0
    for k, a in tensors.items():
        raw = np.ascontiguousarray(a, dtype="<f4").tobytes()
        hdr[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(raw)]}
        blobs.append(raw)
        off += len(raw)
    h = json.dumps(hdr).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def gelu(x):
    return 0.5 * x * (1.0 + _erf(x / math.sqrt(2.0)))


def silu(x):
    return x / (1.0 + np.exp(-x))


def linear(W, prefix, x):
    return x @ W[prefix + ".weight"].T + W[prefix + ".bias"]


def ln(x, eps):
    m = x.mean(-1, keepdims=True)
    v = ((x - m) ** 2).mean(-1, keepdims=True)
    return (x - m) / np.sqrt(v + eps)


def modulate(x, shift, scale):
    return x * (1.0 + scale) + shift


def conv3x3(img, w, b):
    """torch Conv2d(k=3, padding=1) on an [H, W, Cin] image → [H, W, Cout]."""
    h, wd, _ = img.shape
    pad = np.zeros((h + 2, wd + 2, img.shape[2]))
    pad[1:-1, 1:-1] = img
    out = np.zeros((h, wd, w.shape[0])) + b
    for ky in range(3):
        for kx in range(3):
            out += pad[ky : ky + h, kx : kx + wd] @ w[:, :, ky, kx].T
    return out


def rope(x, pos, r, theta):
    """x [L, heads, hd], pos [L, 3]: rotate-half within each axis chunk of r dims."""
    x = x.copy()
    half = r // 2
    freqs = theta ** (-2.0 * np.arange(half) / r)
    for a in range(3):
        ang = pos[:, a : a + 1] * freqs[None, :]
        c, s = np.cos(ang)[:, None, :], np.sin(ang)[:, None, :]
        x1 = x[:, :, a * r : a * r + half].copy()
        x2 = x[:, :, a * r + half : (a + 1) * r].copy()
        x[:, :, a * r : a * r + half] = x1 * c - x2 * s
        x[:, :, a * r + half : (a + 1) * r] = x2 * c + x1 * s
    return x


def sample_plane(plane, a, b):
    """grid_sample(bilinear, border, align_corners=False) at row coord a, col coord b."""
    rows, cols, _ = plane.shape

    def coord(v, res):
        p = min(max(((v + 1.0) * res - 1.0) / 2.0, 0.0), res - 1.0)
        i0 = int(math.floor(p))
        return i0, min(i0 + 1, res - 1), p - i0

    r0, r1, fr = coord(a, rows)
    c0, c1, fc = coord(b, cols)
    return (
        plane[r0, c0] * (1 - fr) * (1 - fc)
        + plane[r0, c1] * (1 - fr) * fc
        + plane[r1, c0] * fr * (1 - fc)
        + plane[r1, c1] * fr * fc
    )


def main():
    W, meta = load_st(sys.argv[1])
    cfg = json.loads(meta["pdfactor_config"])
    I, imeta = load_st(sys.argv[2])
    eps_ln = cfg["ln_eps"]
    C, w, p = cfg["point_dim"], cfg["width"], cfg["patch"]
    H, Wd, D = cfg["plane_res"]
    heads = cfg["heads"]
    hd = w // heads
    r = 2 * (hd // 6)
    u, fdim = cfg["field_upsample"], cfg["field_dim"]

    xyz, rgb = I["xyz_norm"], I["rgb"]
    n = xyz.shape[0]
    inp = np.concatenate([rgb / 127.5 - 1.0, xyz], axis=1)
    # 1. point features
    if "pixel" in I:
        gh, gw = int(imeta["grid_h"]), int(imeta["grid_w"])
        img = np.zeros((gh * gw, 6))
        pix = I["pixel"].astype(np.int64)
        img[pix] = inp
        img = img.reshape(gh, gw, 6)
        y1 = gelu(conv3x3(img, W["featurizer.conv1.weight"], W["featurizer.conv1.bias"]))
        y2 = conv3x3(y1, W["featurizer.conv2.weight"], W["featurizer.conv2.bias"])
        feats = y2.reshape(gh * gw, C)[pix]
    else:
        feats = linear(W, "featurizer.point_mlp.fc2", gelu(linear(W, "featurizer.point_mlp.fc1", inp)))
    # 2. planes
    def cell(v, res):
        return min(max(int(math.floor((v + 1.0) / 2.0 * res)), 0), res - 1)

    planes = [np.full((H, Wd, C), -np.inf), np.full((D, H, C), -np.inf), np.full((Wd, D, C), -np.inf)]
    for i in range(n):
        hi, wi, di = cell(xyz[i, 0], H), cell(xyz[i, 1], Wd), cell(xyz[i, 2], D)
        for k, (a, b) in enumerate([(hi, wi), (di, hi), (wi, di)]):
            planes[k][a, b] = np.maximum(planes[k][a, b], feats[i])
    planes = [np.where(np.isinf(pl), 0.0, pl) for pl in planes]
    # 3. plane tokens (Conv2d(C, w, p, stride p)) + plane embedding
    pw, pb = W["patch_embed.weight"], W["patch_embed.bias"]
    toks, pos, grids = [], [], []
    for k, pl in enumerate(planes):
        A, B, _ = pl.shape
        ta, tb = A // p, B // p
        grids.append((ta, tb))
        patches = pl.reshape(ta, p, tb, p, C).transpose(0, 2, 4, 1, 3).reshape(ta * tb, C * p * p)
        toks.append(patches @ pw.reshape(w, -1).T + pb + W["plane_embed"][k])
        for i in range(ta):
            for j in range(tb):
                pos.append([(i, j, 0), (j, 0, i), (0, i, j)][k])
    nv = sum(t.shape[0] for t in toks)
    # 4. language tokens
    lang = I["lang"][: cfg["max_lang_tokens"]]
    toks.append(linear(W, "lang_proj", lang))
    M = max(H // p, Wd // p, D // p)
    for j in range(lang.shape[0]):
        pos.append((M + j,) * 3)
    x = np.concatenate(toks, 0)
    pos = np.array(pos, dtype=np.float64)
    L = x.shape[0]
    # 5. condition
    c = linear(W, "proprio_embed.fc2", silu(linear(W, "proprio_embed.fc1", I["proprio"])))
    s = silu(c)
    # 6. blocks
    for i in range(cfg["depth"]):
        pre = f"blocks.{i}."
        sh1, sc1, g1, sh2, sc2, g2 = np.split(linear(W, pre + "adaln", s), 6)
        h = modulate(ln(x, eps_ln), sh1, sc1)
        qkv = linear(W, pre + "attn.qkv", h).reshape(L, 3, heads, hd)
        q = rope(qkv[:, 0], pos, r, cfg["rope_theta"])
        k_ = rope(qkv[:, 1], pos, r, cfg["rope_theta"])
        v = qkv[:, 2]
        att = np.einsum("ihd,jhd->hij", q, k_) / math.sqrt(hd)
        att = np.exp(att - att.max(-1, keepdims=True))
        att /= att.sum(-1, keepdims=True)
        o = np.einsum("hij,jhd->ihd", att, v).reshape(L, w)
        x = x + g1 * linear(W, pre + "attn.proj", o)
        h = modulate(ln(x, eps_ln), sh2, sc2)
        x = x + g2 * linear(W, pre + "mlp.fc2", gelu(linear(W, pre + "mlp.fc1", h)))
    # 7. field
    sh, sc = np.split(linear(W, "final_adaln", s), 2)
    ft = linear(W, "field_proj", modulate(ln(x[:nv], eps_ln), sh, sc))
    field, t0 = [], 0
    for ta, tb in grids:
        blk = ft[t0 : t0 + ta * tb].reshape(ta, tb, u, u, fdim).transpose(0, 2, 1, 3, 4).reshape(ta * u, tb * u, fdim)
        field.append(blk)
        t0 += ta * tb

    # 8. latent
    def latent(pt):
        return sample_plane(field[0], pt[0], pt[1]) + sample_plane(field[1], pt[2], pt[0]) + sample_plane(field[2], pt[1], pt[2])

    # 9. denoiser
    xt = I["x_t"]
    t = float(imeta["t"])
    half = cfg["time_freq_dim"] // 2
    fr = np.exp(-math.log(10000.0) * np.arange(half) / half)
    tf = np.concatenate([np.cos(t * fr), np.sin(t * fr)])
    temb = linear(W, "denoiser.time_embed.fc2", silu(linear(W, "denoiser.time_embed.fc1", tf)))
    z = np.stack([latent(row[:3]) for row in xt])
    y = temb + linear(W, "denoiser.cond_proj", z)
    h = linear(W, "denoiser.input_proj", xt)
    for j in range(cfg["denoiser_blocks"]):
        pre = f"denoiser.blocks.{j}."
        shj, scj, gj = np.split(linear(W, pre + "adaln", silu(y)), 3, axis=-1)
        h = h + gj * linear(W, pre + "fc2", silu(linear(W, pre + "fc1", modulate(ln(h, eps_ln), shj, scj))))
    shf, scf = np.split(linear(W, "denoiser.final_adaln", silu(y)), 2, axis=-1)
    eps = linear(W, "denoiser.out", modulate(ln(h, eps_ln), shf, scf))
    # 10. heads
    open_l = linear(W, "open_head.fc2", gelu(linear(W, "open_head.fc1", z)))[:, 0]
    coll_l = linear(W, "collision_head.fc2", gelu(linear(W, "collision_head.fc1", z)))[:, 0]
    save_st(
        sys.argv[3],
        {"field_hw": field[0], "field_dh": field[1], "field_wd": field[2], "eps": eps, "open_logit": open_l, "collision_logit": coll_l},
    )


if __name__ == "__main__":
    main()
