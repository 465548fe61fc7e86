"""Training-side pieces that need no data: the DDPM loss with K noise levels per keyframe on one
encoder pass, BCE heads, loss weights, gradients through scatter-max, and trainability."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from conftest import nano_config
from pdfactor_train.loss import LossWeights, Targets, batch_loss, field_loss, pose_mse, q_sample
from pdfactor_train.model import CloudBatch, PDFactor, scatter_max_planes
from pdfactor_train.schedule import alphas_cumprod
from pdfactor_train.train import parse_args
from test_parity import perturb_


def batch_of(cfg, gen, b=3, n=120, organized=False):
    counts = [n + 17 * i for i in range(b)]
    xyz = torch.rand(sum(counts), 3, generator=gen) * 2 - 1
    rgb = torch.randint(0, 256, (sum(counts), 3), generator=gen, dtype=torch.uint8)
    bidx = torch.cat([torch.full((c,), i) for i, c in enumerate(counts)])
    grid_hw, pixel = None, None
    if organized:
        grid_hw = (12, 20)
        pixel = torch.cat([torch.randperm(240, generator=gen)[:c] for c in counts])
    cloud = CloudBatch(xyz, rgb, bidx, b, grid_hw, pixel)
    lang = torch.randn(b, 5, cfg.lang_dim, generator=gen)
    lang_len = torch.tensor([5, 2, 3][:b])
    proprio = torch.randn(b, 10, generator=gen)
    tg = Targets(action=torch.rand(b, 9, generator=gen) * 1.6 - 0.8,
                 open=torch.tensor([1.0, 0.0, 1.0][:b]), collision=torch.tensor([0.0, 1.0, 1.0][:b]))
    return cloud, lang, lang_len, proprio, tg


def test_q_sample_is_the_forward_process():
    cfg = nano_config()
    ab = alphas_cumprod(cfg.diffusion)
    a0 = torch.randn(2, 9)
    t = torch.tensor([[0, 49, 20], [3, 3, 10]])
    noise = torch.randn(2, 3, 9)
    a_t = q_sample(a0, t, noise, ab)
    for i in range(2):
        for j in range(3):
            abt = float(ab[t[i, j]])
            want = math.sqrt(abt) * a0[i] + math.sqrt(1 - abt) * noise[i, j]
            assert torch.allclose(a_t[i, j], want, atol=1e-6)
    # Last step of the cosine schedule is (almost) pure noise, the first (almost) clean.
    assert float(ab[-1]) < 1e-3 and float(ab[0]) > 0.99


def test_k_noise_levels_share_one_encoder_pass():
    cfg = nano_config()
    torch.manual_seed(0)
    model = PDFactor(cfg)
    perturb_(model, torch.Generator().manual_seed(1))
    calls = {"enc": 0, "den": 0}
    model.blocks[0].register_forward_hook(lambda *a: calls.__setitem__("enc", calls["enc"] + 1))
    model.denoiser.register_forward_hook(lambda *a: calls.__setitem__("den", calls["den"] + 1))
    gen = torch.Generator().manual_seed(2)
    cloud, lang, lang_len, proprio, tg = batch_of(cfg, gen)
    out = batch_loss(model, cloud, lang, proprio, tg, k=64, lang_len=lang_len, generator=gen)
    assert calls == {"enc": 1, "den": 1}
    assert out.timesteps.shape == (3, 64) and out.noise.shape == (3, 64, 9)
    assert all(len(set(row.tolist())) > 10 for row in out.timesteps)  # levels differ within a keyframe
    # The pose loss is the MSE of ε̂ at the noised actions against the noise that was added.
    enc = model.encode(cloud, lang, proprio, lang_len=lang_len)
    a_t = q_sample(tg.action, out.timesteps, out.noise, alphas_cumprod(cfg.diffusion))
    eps = model.denoise(enc.field, a_t, out.timesteps)
    assert torch.allclose(out.pose, ((eps - out.noise) ** 2).mean(), atol=1e-6)


def test_loss_weights_and_bce_heads():
    cfg = nano_config()
    model = PDFactor(cfg)
    perturb_(model, torch.Generator().manual_seed(3))
    gen = torch.Generator().manual_seed(4)
    cloud, lang, lang_len, proprio, tg = batch_of(cfg, gen)
    enc = model.encode(cloud, lang, proprio, lang_len=lang_len)
    w = LossWeights(pose=2.0, open=3.0, collision=5.0)
    out = field_loss(model, enc.field, tg, k=8, weights=w, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(out.total, 2 * out.pose + 3 * out.open + 5 * out.collision)
    # BCE on the logits read at the target translations.
    z = model.sample_field(enc.field, tg.action[:, None, :3])[:, 0]
    lo, lc = model.heads(z)
    p = torch.sigmoid(lo)
    want = -(tg.open * p.log() + (1 - tg.open) * (1 - p).log()).mean()
    assert torch.allclose(out.open, want, atol=1e-6)
    assert torch.allclose(out.collision, F.binary_cross_entropy(torch.sigmoid(lc), tg.collision), atol=1e-6)
    # Same generator state → same loss (seeded training).
    out2 = field_loss(model, enc.field, tg, k=8, weights=w, generator=torch.Generator().manual_seed(5))
    assert torch.equal(out.total, out2.total)


def test_translation_weight_in_pose_loss():
    # Weighted mean: 1 is the plain MSE; w puts w/(3w+6) of the pose loss on each translation number.
    gen = torch.Generator().manual_seed(11)
    eps, noise = torch.randn(4, 5, 9, generator=gen), torch.randn(4, 5, 9, generator=gen)
    sq = (eps - noise) ** 2
    assert torch.allclose(pose_mse(eps, noise, 1.0), sq.mean())
    want = (4.0 * sq[..., :3].sum(-1) + sq[..., 3:].sum(-1)).mean() / 18.0
    assert torch.allclose(pose_mse(eps, noise, 4.0), want)
    # Error only in translation: the weighted loss grows by 4·9/18 = 2x; only in rotation it shrinks to 9/18.
    only_t = noise.clone()
    only_t[..., :3] += 1.0
    assert torch.allclose(pose_mse(only_t, noise, 4.0), 2.0 * pose_mse(only_t, noise, 1.0))
    only_r = noise.clone()
    only_r[..., 3:] += 1.0
    assert torch.allclose(pose_mse(only_r, noise, 4.0), 0.5 * pose_mse(only_r, noise, 1.0))
    with pytest.raises(ValueError):
        pose_mse(eps, noise, 0.0)
    with pytest.raises(SystemExit):
        parse_args(["--data", "d", "--out", "o", "--w-translation", "0"])
    assert parse_args(["--data", "d", "--out", "o"]).w_translation == 1.0
    # field_loss uses it.
    cfg = nano_config()
    model = PDFactor(cfg)
    perturb_(model, torch.Generator().manual_seed(12))
    cloud, lang, lang_len, proprio, tg = batch_of(cfg, torch.Generator().manual_seed(13))
    enc = model.encode(cloud, lang, proprio, lang_len=lang_len)
    out = field_loss(model, enc.field, tg, k=4, weights=LossWeights(translation=3.0),
                     generator=torch.Generator().manual_seed(14))
    a_t = q_sample(tg.action, out.timesteps, out.noise, alphas_cumprod(cfg.diffusion))
    e = model.denoise(enc.field, a_t, out.timesteps)
    assert torch.allclose(out.pose, pose_mse(e, out.noise, 3.0), atol=1e-6)


@pytest.mark.parametrize("organized", [False, True])
def test_gradients_reach_every_parameter(organized):
    cfg = nano_config()
    model = PDFactor(cfg)
    perturb_(model, torch.Generator().manual_seed(6))
    gen = torch.Generator().manual_seed(7)
    cloud, lang, lang_len, proprio, tg = batch_of(cfg, gen, organized=organized)
    out = batch_loss(model, cloud, lang, proprio, tg, k=16, lang_len=lang_len, generator=gen)
    out.total.backward()
    unused = "featurizer.point_mlp." if organized else "featurizer.conv"
    for name, p in model.named_parameters():
        if name.startswith(unused):
            assert p.grad is None or float(p.grad.abs().max()) == 0.0, name
        else:
            assert p.grad is not None and torch.isfinite(p.grad).all(), name
            assert float(p.grad.abs().max()) > 0.0, f"no gradient reaches {name}"


def test_training_init_predicts_zero_noise_and_still_learns():
    cfg = nano_config()
    model = PDFactor(cfg)  # training init
    for name in model.zero_init_names():
        assert float(model.get_parameter(name).detach().abs().max()) == 0.0, name
    gen = torch.Generator().manual_seed(8)
    cloud, lang, lang_len, proprio, tg = batch_of(cfg, gen)
    out = batch_loss(model, cloud, lang, proprio, tg, k=32, lang_len=lang_len, generator=gen)
    assert torch.allclose(out.pose, (out.noise ** 2).mean())  # ε̂ = 0
    out.total.backward()
    assert float(model.denoiser.out.weight.grad.abs().max()) > 0  # the zero output layer learns
    # The heads' BCE reaches the zero gates through the field: the blocks can open.
    assert float(model.blocks[0].adaln.weight.grad.abs().max()) > 0


def test_scatter_max_routes_gradients_to_the_winning_point():
    # Points 0 and 1 share every cell (HW, DH, WD); point 2 is alone.
    xyz = torch.tensor([[-0.9, -0.9, -0.9], [-0.95, -0.95, -0.95], [0.9, 0.9, 0.9]])
    feats = torch.tensor([[1.0, -3.0], [2.0, -4.0], [-5.0, -6.0]], requires_grad=True)
    planes = scatter_max_planes(xyz, feats, torch.zeros(3, dtype=torch.long), 1, [4, 4, 4])
    p0 = planes[0].detach()
    assert float(p0[0, 0, 0, 0]) == 2.0 and float(p0[0, 1, 0, 0]) == -3.0
    assert float(p0[0, 0, 3, 3]) == -5.0  # negative maxima are kept, not clipped at 0
    assert float(planes[1].detach()[0, :, 1, 1].abs().sum()) == 0.0  # empty cells are 0
    sum(p.sum() for p in planes).backward()
    assert feats.grad.tolist() == [[0.0, 3.0], [3.0, 0.0], [3.0, 3.0]]


def test_overfits_one_keyframe():
    """A few hundred steps on one keyframe drive the denoising loss well down and both BCEs to
    ~0: the loss, the field sampling and the optimiser plumbing train."""
    torch.manual_seed(0)
    cfg = nano_config()
    model = PDFactor(cfg)
    gen = torch.Generator().manual_seed(9)
    cloud, lang, lang_len, proprio, tg = batch_of(cfg, gen, b=1)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    ab = alphas_cumprod(cfg.diffusion)
    hist = []
    for step in range(200):
        out = batch_loss(model, cloud, lang, proprio, tg, k=128, lang_len=lang_len, generator=gen, ab=ab)
        opt.zero_grad()
        out.total.backward()
        opt.step()
        hist.append((out.pose.item(), out.open.item(), out.collision.item()))
    first = sum(h[0] for h in hist[:10]) / 10
    last = sum(h[0] for h in hist[-20:]) / 20
    print(f"\noverfit: pose loss {first:.3f} -> {last:.3f}, bce {hist[-1][1]:.4f} {hist[-1][2]:.4f}")
    assert last < 0.1 * first, (first, last)
    assert hist[-1][1] < 0.05 and hist[-1][2] < 0.05, hist[-1]
