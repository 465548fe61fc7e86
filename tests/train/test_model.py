"""Config JSON and initialisation of the torch model (the parts the parity test cannot see:
parity uses fully random weights)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from conftest import nano_config
from pdfactor_train.config import ModelConfig
from pdfactor_train.model import CloudBatch, PDFactor


def test_config_json_round_trip_and_strictness():
    c = nano_config()
    assert ModelConfig.from_json(c.to_json()) == c
    d = json.loads(c.to_json())
    d["depht"] = 3
    with pytest.raises(ValueError, match="depht"):
        ModelConfig.from_dict(d)
    d = json.loads(c.to_json())
    del d["diffusion"]  # required by the Rust serde struct too
    with pytest.raises(ValueError, match="diffusion"):
        ModelConfig.from_dict(d)
    d = json.loads(c.to_json())
    d["plane_res"] = [16, 10, 8]
    with pytest.raises(ValueError, match=r"plane_res\[1\]"):
        ModelConfig.from_dict(d)


def test_training_initialisation():
    cfg = ModelConfig.micro()
    model = PDFactor(cfg)
    model.reset_parameters(torch.Generator().manual_seed(0))
    zero = set(model.zero_init_names())
    assert {"blocks.3.adaln.weight", "final_adaln.bias", "denoiser.out.weight",
            "denoiser.blocks.2.adaln.weight"} <= zero
    for name, p in model.named_parameters():
        p = p.detach()
        if name in zero or name.endswith(".bias"):
            assert float(p.abs().max()) == 0.0, name
        elif name == "plane_embed":
            assert 0.015 < float(p.std()) < 0.025
        else:
            # Xavier-uniform with torch's fans (conv: in·k·k, out·k·k), as Rust's Init::Xavier.
            rf = p[0, 0].numel() if p.dim() > 2 else 1
            a = math.sqrt(6.0 / (p[0].numel() + p.shape[0] * rf))
            assert float(p.abs().max()) <= a + 1e-7, name
            assert float(p.abs().max()) > 0.8 * a, name


@pytest.mark.parametrize("name", ["micro", "press_button", "robosuite", "micro_fine", "nine_tasks"])
def test_shipped_weights_load_as_the_micro_network(name):
    """models/*.safetensors are read in the exported layout (every tensor of the config, right
    shapes) and are trained weights, not the seeded initialisation; only the second stage has a
    zoom factor."""
    from conftest import REPO, moved_from_init
    from pdfactor_train.export import load_safetensors, read_zoom

    path = REPO / "models" / f"{name}.safetensors"
    m = load_safetensors(path)
    assert m.cfg == ModelConfig.micro()
    assert moved_from_init(m)
    assert read_zoom(path) == (3.0 if name == "micro_fine" else None)


def test_cpu_attention_is_sdpa_with_masked_keys():
    """The explicit CPU attention gives SDPA's values and gradients, masked keys included."""
    import torch.nn.functional as F

    from pdfactor_train.model import explicit_attention

    gen = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, 3, 7, 8, generator=gen, requires_grad=True) for _ in range(3))
    mask = torch.ones(2, 1, 1, 7, dtype=torch.bool)
    mask[1, ..., 5:] = False
    outs, grads = [], []
    for fn in (explicit_attention, lambda q, k, v, m: F.scaled_dot_product_attention(q, k, v, attn_mask=m)):
        o = fn(q, k, v, mask)
        g = torch.autograd.grad((o * torch.arange(8.0)).sum(), (q, k, v))
        outs.append(o)
        grads.append(g)
    assert torch.allclose(outs[0], outs[1], atol=1e-5)
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-5)
    assert grads[0][1][1, :, 5:].abs().max() == 0  # no gradient reaches a masked key


def test_padded_language_batch_encodes_each_observation_as_alone():
    """Padding a batch's language to its longest instruction (and masking it) leaves each
    observation's field as if it were encoded alone, as the Rust node runs it."""
    from test_loss import batch_of
    from test_parity import perturb_

    cfg = nano_config()
    model = PDFactor(cfg).eval()
    perturb_(model, torch.Generator().manual_seed(5))
    cloud, lang, lang_len, proprio, _ = batch_of(cfg, torch.Generator().manual_seed(6))
    with torch.no_grad():
        batched = model.encode(cloud, lang, proprio, lang_len=lang_len).field
        for i in range(cloud.batch_size):
            sel = cloud.batch == i
            one = CloudBatch.single(cloud.xyz[sel], cloud.rgb[sel])
            alone = model.encode(one, lang[i:i + 1, :int(lang_len[i])], proprio[i:i + 1]).field
            for pb, pa in zip(batched, alone):
                assert torch.allclose(pb[i:i + 1], pa, atol=1e-5)
