#!/usr/bin/env python3
"""PyTorch (eager, float32, CPU) implementation of the PDFactor forward pass from the contract
in src/core/model/weights.rs / src/core/model/network.rs, with torch's own ops (Conv2d, grid_sample,
scaled_dot_product_attention, GELU). Two uses:

- agreement: `torch_forward.py W.safetensors IN.safetensors OUT.safetensors` writes the same
  outputs as numpy_forward.py (field planes, eps, head logits), checked by the Rust test
  `model::reference::torch_reference_agrees` when $PDFACTOR_TORCH_PYTHON names a Python with
  torch;
- speed: `... --time N` also prints `torch_encoder_ms: X`, the median over N runs of the part
  `Model::transform` runs in Rust (blocks + final norm + field projection, from the token
  matrix), with torch.set_num_threads(2) unless $PDFACTOR_TORCH_THREADS says otherwise.
  `cargo bench --bench torch_compare` drives it and prints the ratio.
"""
import json
import math
import os
import struct
import sys
import time

import torch
import torch.nn.functional as F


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
        out[k] = torch.frombuffer(bytearray(data[s:e]), dtype=torch.float32).reshape(v["shape"]).clone()
    return out, meta


def save_st(path, tensors):
    hdr, blobs, off = {}, [], 0
    for k, a in tensors.items():
        raw = a.detach().contiguous().to(torch.float32).numpy().tobytes()
        hdr[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(raw)]}
        blobs.append(raw)
        off += len(raw)
    h = json.dumps(hdr).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def lin(W, p, x):
    return F.linear(x, W[p + ".weight"], W[p + ".bias"])


def modulate(x, shift, scale):
    return x * (1 + scale) + shift


def rope_tables(pos, r, theta):
    half = r // 2
    freqs = theta ** (-2.0 * torch.arange(half, dtype=torch.float64) / r)
    ang = pos.to(torch.float64)[:, :, None] * freqs[None, None, :]  # [L, 3, half]
    return torch.cos(ang).float(), torch.sin(ang).float()


def apply_rope(x, cos, sin, r):
    """x [L, heads, hd]; rotate-half within each axis chunk."""
    half = r // 2
    parts = []
    for a in range(3):
        c, s = cos[:, a, None, :], sin[:, a, None, :]
        x1 = x[..., a * r : a * r + half]
        x2 = x[..., a * r + half : (a + 1) * r]
        parts += [x1 * c - x2 * s, x2 * c + x1 * s]
    parts.append(x[..., 3 * r :])
    return torch.cat(parts, -1)


class Net:
    def __init__(self, W, cfg):
        self.W, self.cfg = W, cfg
        self.eps = cfg["ln_eps"]
        self.w, self.heads = cfg["width"], cfg["heads"]
        self.hd = self.w // self.heads
        self.r = 2 * (self.hd // 6)

    def tokens(self, I, imeta):
        W, cfg = self.W, self.cfg
        C, p = cfg["point_dim"], cfg["patch"]
        H, Wd, D = cfg["plane_res"]
        xyz, rgb = I["xyz_norm"], I["rgb"]
        inp = torch.cat([rgb / 127.5 - 1.0, xyz], 1)
        if "pixel" in I:
            gh, gw = int(imeta["grid_h"]), int(imeta["grid_w"])
            pix = I["pixel"].long()
            img = torch.zeros(gh * gw, 6)
            img[pix] = inp
            img = img.reshape(gh, gw, 6).permute(2, 0, 1)[None]
            y = F.conv2d(F.gelu(F.conv2d(img, W["featurizer.conv1.weight"], W["featurizer.conv1.bias"], padding=1)),
                         W["featurizer.conv2.weight"], W["featurizer.conv2.bias"], padding=1)
            feats = y[0].reshape(C, -1).T[pix]
        else:
            feats = lin(W, "featurizer.point_mlp.fc2", F.gelu(lin(W, "featurizer.point_mlp.fc1", inp)))

        def cell(v, res):
            return torch.clamp(torch.floor((v + 1.0) / 2.0 * res), 0, res - 1).long()

        hi, wi, di = cell(xyz[:, 0], H), cell(xyz[:, 1], Wd), cell(xyz[:, 2], D)
        toks, pos, self.grids = [], [], []
        for k, (a, b, ra, rb) in enumerate([(hi, wi, H, Wd), (di, hi, D, H), (wi, di, Wd, D)]):
            plane = torch.full((ra * rb, C), -math.inf)
            plane = plane.scatter_reduce(0, (a * rb + b)[:, None].expand(-1, C), feats, reduce="amax")
            plane = torch.where(torch.isinf(plane), torch.zeros_like(plane), plane)
            img = plane.reshape(ra, rb, C).permute(2, 0, 1)[None]
            t = F.conv2d(img, W["patch_embed.weight"], W["patch_embed.bias"], stride=p)[0]  # [w, ta, tb]
            ta, tb = t.shape[1], t.shape[2]
            self.grids.append((ta, tb))
            toks.append(t.reshape(self.w, -1).T + W["plane_embed"][k])
            ii, jj = torch.meshgrid(torch.arange(ta), torch.arange(tb), indexing="ij")
            ii, jj, zz = ii.reshape(-1), jj.reshape(-1), torch.zeros(ta * tb, dtype=torch.long)
            pos.append(torch.stack([(ii, jj, zz), (jj, zz, ii), (zz, ii, jj)][k], 1))
        self.nv = sum(t.shape[0] for t in toks)
        lang = I["lang"][: cfg["max_lang_tokens"]]
        toks.append(lin(W, "lang_proj", lang))
        M = max(H // p, Wd // p, D // p)
        pos.append((M + torch.arange(lang.shape[0]))[:, None].expand(-1, 3))
        self.pos = torch.cat(pos, 0)
        self.cos, self.sin = rope_tables(self.pos, self.r, cfg["rope_theta"])
        c = lin(W, "proprio_embed.fc2", F.silu(lin(W, "proprio_embed.fc1", I["proprio"])))
        return torch.cat(toks, 0), F.silu(c)

    def transform(self, x, s):
        W, cfg, w = self.W, self.cfg, self.w
        L = x.shape[0]
        for i in range(cfg["depth"]):
            pre = f"blocks.{i}."
            sh1, sc1, g1, sh2, sc2, g2 = lin(W, pre + "adaln", s).chunk(6)
            h = modulate(F.layer_norm(x, (w,), eps=self.eps), sh1, sc1)
            qkv = lin(W, pre + "attn.qkv", h).reshape(L, 3, self.heads, self.hd)
            q = apply_rope(qkv[:, 0], self.cos, self.sin, self.r).transpose(0, 1)
            k = apply_rope(qkv[:, 1], self.cos, self.sin, self.r).transpose(0, 1)
            v = qkv[:, 2].transpose(0, 1)
            o = F.scaled_dot_product_attention(q[None], k[None], v[None])[0].transpose(0, 1).reshape(L, w)
            x = x + g1 * lin(W, pre + "attn.proj", o)
            h = modulate(F.layer_norm(x, (w,), eps=self.eps), sh2, sc2)
            x = x + g2 * lin(W, pre + "mlp.fc2", F.gelu(lin(W, pre + "mlp.fc1", h)))
        sh, sc = lin(W, "final_adaln", s).chunk(2)
        ft = lin(W, "field_proj", modulate(F.layer_norm(x[: self.nv], (w,), eps=self.eps), sh, sc))
        u, f = cfg["field_upsample"], cfg["field_dim"]
        field, t0 = [], 0
        for ta, tb in self.grids:
            blk = ft[t0 : t0 + ta * tb].reshape(ta, tb, u, u, f).permute(0, 2, 1, 3, 4).reshape(ta * u, tb * u, f)
            field.append(blk)
            t0 += ta * tb
        return field

    def latent(self, field, pts):
        z = 0
        for plane, (ra, cb) in zip(field, [(0, 1), (2, 0), (1, 2)]):
            img = plane.permute(2, 0, 1)[None]  # [1, f, rows, cols]
            grid = torch.stack([pts[:, cb], pts[:, ra]], -1)[None, :, None, :]  # (x=col, y=row)
            z = z + F.grid_sample(img, grid, mode="bilinear", padding_mode="border", align_corners=False)[0, :, :, 0].T
        return z

    def denoise(self, field, xt, t):
        W, cfg = self.W, self.cfg
        dw = cfg["denoiser_width"]
        half = cfg["time_freq_dim"] // 2
        fr = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
        tf = torch.cat([torch.cos(t * fr), torch.sin(t * fr)])
        temb = lin(W, "denoiser.time_embed.fc2", F.silu(lin(W, "denoiser.time_embed.fc1", tf)))
        z = self.latent(field, xt[:, :3])
        y = temb + lin(W, "denoiser.cond_proj", z)
        h = lin(W, "denoiser.input_proj", xt)
        for j in range(cfg["denoiser_blocks"]):
            pre = f"denoiser.blocks.{j}."
            sh, sc, g = lin(W, pre + "adaln", F.silu(y)).chunk(3, -1)
            h = h + g * lin(W, pre + "fc2", F.silu(lin(W, pre + "fc1", modulate(F.layer_norm(h, (dw,), eps=self.eps), sh, sc))))
        sh, sc = lin(W, "denoiser.final_adaln", F.silu(y)).chunk(2, -1)
        eps = lin(W, "denoiser.out", modulate(F.layer_norm(h, (dw,), eps=self.eps), sh, sc))
        open_l = lin(W, "open_head.fc2", F.gelu(lin(W, "open_head.fc1", z)))[:, 0]
        coll_l = lin(W, "collision_head.fc2", F.gelu(lin(W, "collision_head.fc1", z)))[:, 0]
        return eps, open_l, coll_l


def sgemm_gflops(n: int, reps: int = 15) -> float:
    """torch.mm on n×n float32 matrices (this process's threads): median GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    c = torch.empty(n, n)
    times = []
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        torch.mm(a, b, out=c)
        times.append(time.perf_counter() - t0)
    times = sorted(times[1:])
    return 2.0 * n**3 / times[len(times) // 2] / 1e9


def main():
    torch.set_num_threads(int(os.environ.get("PDFACTOR_TORCH_THREADS", "2")))
    W, meta = load_st(sys.argv[1])
    cfg = json.loads(meta["pdfactor_config"])
    I, imeta = load_st(sys.argv[2])
    reps = int(sys.argv[sys.argv.index("--time") + 1]) if "--time" in sys.argv else 0
    net = Net(W, cfg)
    with torch.inference_mode():
        x, s = net.tokens(I, imeta)
        field = net.transform(x, s)
        if reps:
            times = []
            for _ in range(reps + 1):
                t0 = time.perf_counter()
                net.transform(x, s)
                times.append((time.perf_counter() - t0) * 1e3)
            times = sorted(times[1:])
            print(f"torch_encoder_ms: {times[len(times) // 2]:.3f}")
            print(f"torch_sgemm_gflops: {sgemm_gflops(1024):.1f}")
        out = {"field_hw": field[0], "field_dh": field[1], "field_wd": field[2]}
        if "x_t" in I:
            eps, open_l, coll_l = net.denoise(field, I["x_t"], float(imeta["t"]))
            out.update({"eps": eps, "open_logit": open_l, "collision_logit": coll_l})
        save_st(sys.argv[3], out)


if __name__ == "__main__":
    main()
