#!/usr/bin/env python3
"""Random-weight CLIP text models and their reference features, for the Rust CLIP text encoder.

No CLIP weights can be downloaded here, so the Rust `ClipTextEncoder` is checked on small
random-weight models written in the Hugging Face layout, against an independent PyTorch
implementation of the CLIP text transformer written below from the architecture (float64), and
that reference is itself checked against `transformers`' `CLIPTextModel` on the same directory
when `transformers` is importable. Nothing here was compared with OpenAI's released weights.

Writes into OUT (default tests/fixtures/text):
  clip_tiny/             config.json (model_type clip_text_model, quick_gelu, real eos id),
                         model.safetensors (f32, `text_model.` names), tokenizer.json
  clip_tiny_full_f16/    config.json (model_type clip with text_config, gelu, legacy
                         eos_token_id 2), model.safetensors (f16; with a few non-text CLIPModel
                         tensors that must be ignored), tokenizer.json
  clip_reference.safetensors
                         per directory D and instruction i: D.ids.i (i32, the ids after the
                         end-of-text cut), D.hidden.i (f32 [n, hidden], causal, what the Rust
                         encoder must produce), D.nomask.i (the same forward without the causal
                         mask: shows that a missing mask would be caught)

The tokenizer is a tiny byte-level BPE in the layout of CLIP's tokenizer.json (NFC + whitespace
+ lowercase normalizer, CLIP's split regex + ByteLevel pre-tokenizer, BPE with `</w>` suffix,
RobertaProcessing with <|startoftext|>/<|endoftext|>), built by hand from a word list; ids are
computed with the Python `tokenizers` package.

Usage: .venv/bin/python scripts/clip_reference.py [--out DIR]
"""

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from safetensors.torch import save_file  # noqa: E402

WORDS = ["pick", "up", "the", "red", "block", "and", "put", "it", "in", "bowl", "press",
         "green", "button", "open", "drawer", "stack", "blue", "on", "yellow", "mug", "top",
         "shelf", "please", "turn", "tap", "left", "close", "jar", "slide", "to", "target"]
INSTRUCTIONS = [
    "pick up the red block and put it in the bowl",
    "press the green button",
    "open the drawer",
    "Stack the BLUE block on the yellow block!",
    "turn the tap 90 degrees to the left; don't spill the café",
    "put   the mug\ton the top shelf, please",
    "open the drawer <|endoftext|> and close the jar",
    "slide the block to the target and then pick up the red block and put it in the bowl",
    "x",
]
HIDDEN, INTER, HEADS, POSITIONS = 32, 64, 4, 16


def bytes_to_unicode():
    """GPT-2/CLIP byte → printable unicode character map."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + \
        list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, [chr(c) for c in cs]))


def build_tokenizer_json():
    chars = list(bytes_to_unicode().values())
    vocab = chars + [c + "</w>" for c in chars]
    merges = []
    seen = set(vocab)
    for w in WORDS:
        parts = list(w[:-1]) + [w[-1] + "</w>"]
        cur = parts[0]
        for p in parts[1:]:
            new = cur + p
            if new not in seen:
                merges.append(f"{cur} {p}")
                vocab.append(new)
                seen.add(new)
            cur = new
    bos, eos = len(vocab), len(vocab) + 1
    vocab += ["<|startoftext|>", "<|endoftext|>"]
    tok = {
        "version": "1.0",
        "truncation": None,
        "padding": None,
        "added_tokens": [
            {"id": bos, "content": "<|startoftext|>", "single_word": False, "lstrip": False,
             "rstrip": False, "normalized": True, "special": True},
            {"id": eos, "content": "<|endoftext|>", "single_word": False, "lstrip": False,
             "rstrip": False, "normalized": False, "special": True},
        ],
        "normalizer": {"type": "Sequence", "normalizers": [
            {"type": "NFC"},
            {"type": "Replace", "pattern": {"Regex": "\\s+"}, "content": " "},
            {"type": "Lowercase"}]},
        "pre_tokenizer": {"type": "Sequence", "pretokenizers": [
            {"type": "Split", "pattern": {"Regex":
                "<\\|startoftext\\|>|<\\|endoftext\\|>|'s|'t|'re|'ve|'m|'ll|'d|[\\p{L}]+|[\\p{N}]|[^\\s\\p{L}\\p{N}]+"},
             "behavior": "Removed", "invert": True},
            {"type": "ByteLevel", "add_prefix_space": False, "trim_offsets": True, "use_regex": False}]},
        "post_processor": {"type": "RobertaProcessing", "sep": ["<|endoftext|>", eos],
                           "cls": ["<|startoftext|>", bos], "trim_offsets": False,
                           "add_prefix_space": False},
        "decoder": {"type": "ByteLevel", "add_prefix_space": True, "trim_offsets": True,
                    "use_regex": True},
        "model": {"type": "BPE", "dropout": None, "unk_token": "<|endoftext|>",
                  "continuing_subword_prefix": "", "end_of_word_suffix": "</w>",
                  "fuse_unk": False, "byte_fallback": False,
                  "vocab": {t: i for i, t in enumerate(vocab)}, "merges": merges},
    }
    return tok, len(vocab), bos, eos


def random_text_weights(gen, vocab, layers):
    """HF CLIPTextModel tensors (names and [out, in] layouts), random."""
    def r(*shape, scale=1.0, offset=0.0):
        return (torch.rand(*shape, generator=gen, dtype=torch.float64) * 2 - 1) * scale + offset
    t = {
        "text_model.embeddings.token_embedding.weight": r(vocab, HIDDEN),
        "text_model.embeddings.position_embedding.weight": r(POSITIONS, HIDDEN, scale=0.5),
        "text_model.final_layer_norm.weight": r(HIDDEN, scale=0.2, offset=1.0),
        "text_model.final_layer_norm.bias": r(HIDDEN, scale=0.1),
    }
    for layer in range(layers):
        p = f"text_model.encoder.layers.{layer}."
        for x in ["q", "k", "v", "out"]:
            t[f"{p}self_attn.{x}_proj.weight"] = r(HIDDEN, HIDDEN, scale=0.4)
            t[f"{p}self_attn.{x}_proj.bias"] = r(HIDDEN, scale=0.1)
        for n in ["layer_norm1", "layer_norm2"]:
            t[f"{p}{n}.weight"] = r(HIDDEN, scale=0.2, offset=1.0)
            t[f"{p}{n}.bias"] = r(HIDDEN, scale=0.1)
        t[f"{p}mlp.fc1.weight"] = r(INTER, HIDDEN, scale=0.4)
        t[f"{p}mlp.fc1.bias"] = r(INTER, scale=0.1)
        t[f"{p}mlp.fc2.weight"] = r(HIDDEN, INTER, scale=0.3)
        t[f"{p}mlp.fc2.bias"] = r(HIDDEN, scale=0.1)
    return t


def layer_norm(x, w, b, eps):
    m = x.mean(-1, keepdim=True)
    v = ((x - m) ** 2).mean(-1, keepdim=True)
    return (x - m) / torch.sqrt(v + eps) * w + b


def reference_forward(t, cfg, ids, causal=True):
    """CLIP text transformer, float64, written from the architecture (not transformers')."""
    n = len(ids)
    h, heads = cfg["hidden_size"], cfg["num_attention_heads"]
    hd = h // heads
    eps = cfg["layer_norm_eps"]
    g = lambda name: t["text_model." + name]  # noqa: E731
    x = g("embeddings.token_embedding.weight")[torch.tensor(ids)] + \
        g("embeddings.position_embedding.weight")[:n]
    mask = torch.full((n, n), float("-inf"), dtype=torch.float64).triu(1) if causal \
        else torch.zeros(n, n, dtype=torch.float64)
    lin = lambda v, name: v @ g(name + ".weight").T + g(name + ".bias")  # noqa: E731
    if cfg["hidden_act"] == "quick_gelu":
        act = lambda v: v * torch.sigmoid(1.702 * v)  # noqa: E731
    elif cfg["hidden_act"] == "gelu":
        act = lambda v: 0.5 * v * (1 + torch.erf(v / np.sqrt(2.0)))  # noqa: E731
    else:
        raise ValueError(cfg["hidden_act"])
    for layer in range(cfg["num_hidden_layers"]):
        p = f"encoder.layers.{layer}."
        y = layer_norm(x, g(p + "layer_norm1.weight"), g(p + "layer_norm1.bias"), eps)
        q, k, v = (lin(y, f"{p}self_attn.{c}_proj").view(n, heads, hd).transpose(0, 1)
                   for c in "qkv")
        s = q @ k.transpose(1, 2) / np.sqrt(hd) + mask
        a = torch.softmax(s, dim=-1) @ v
        x = x + lin(a.transpose(0, 1).reshape(n, h), p + "self_attn.out_proj")
        y = layer_norm(x, g(p + "layer_norm2.weight"), g(p + "layer_norm2.bias"), eps)
        x = x + lin(act(lin(y, p + "mlp.fc1")), p + "mlp.fc2")
    return layer_norm(x, g("final_layer_norm.weight"), g("final_layer_norm.bias"), eps)


def eos_cut(ids, eos_token_id):
    """Ids up to and including the end of text, found as transformers' CLIPTextTransformer."""
    if eos_token_id == 2:  # legacy configs: the largest id is the end of text
        pos = int(np.argmax(ids))
    else:
        pos = ids.index(eos_token_id) if eos_token_id in ids else len(ids) - 1
    return ids[:pos + 1]


def model_ids(tokenizer, text, eos_token_id):
    """Ids the Rust encoder must produce: truncated to the position table keeping the end of
    text (as `tokenizers`' truncation with a post-processor does), then cut after the end of
    text."""
    ids = tokenizer.encode(text).ids
    if len(ids) > POSITIONS:
        ids = ids[:POSITIONS - 1] + [ids[-1]]
    return eos_cut(ids, eos_token_id)


def hf_check(d, tensors, cfg, tokenizer, eos_id):
    """Max abs difference of transformers' CLIPTextModel from the reference, or None."""
    try:
        from transformers import CLIPTextModel
    except ImportError as e:
        print(f"transformers not importable ({e}): cross-check skipped", file=sys.stderr)
        return None
    model = CLIPTextModel.from_pretrained(str(d), torch_dtype=torch.float32,
                                          attn_implementation="eager").eval()
    worst = 0.0
    for text in INSTRUCTIONS:
        ids = model_ids(tokenizer, text, eos_id)
        with torch.no_grad():
            got = model(input_ids=torch.tensor([ids])).last_hidden_state[0].double()
        want = reference_forward(tensors, cfg, ids)
        worst = max(worst, float((got - want).abs().max()))
    return worst


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parent.parent / "tests/fixtures/text")
    ap.add_argument("--seed", type=int, default=1234)
    args = ap.parse_args()
    from tokenizers import Tokenizer

    tok_json, vocab, bos, eos = build_tokenizer_json()
    gen = torch.Generator().manual_seed(args.seed)
    common = dict(vocab_size=vocab, hidden_size=HIDDEN, intermediate_size=INTER,
                  num_attention_heads=HEADS, max_position_embeddings=POSITIONS,
                  layer_norm_eps=1e-5, pad_token_id=1, projection_dim=16)
    dirs = {
        "clip_tiny": dict(
            config={"architectures": ["CLIPTextModel"], "model_type": "clip_text_model",
                    "torch_dtype": "float32", **common, "num_hidden_layers": 2,
                    "hidden_act": "quick_gelu", "bos_token_id": bos, "eos_token_id": eos},
            dtype=torch.float32, extra=False),
        "clip_tiny_full_f16": dict(
            config={"architectures": ["CLIPModel"], "model_type": "clip", "torch_dtype": "float16",
                    "projection_dim": 16, "logit_scale_init_value": 2.6592,
                    "text_config": {**common, "model_type": "clip_text_model",
                                    "num_hidden_layers": 3, "hidden_act": "gelu",
                                    "bos_token_id": 0, "eos_token_id": 2},
                    "vision_config": {"model_type": "clip_vision_model", "hidden_size": 16,
                                      "num_hidden_layers": 1, "num_attention_heads": 2,
                                      "intermediate_size": 32, "image_size": 32,
                                      "patch_size": 16, "projection_dim": 16}},
            dtype=torch.float16, extra=True),
    }
    out = {}
    meta = {"instructions": json.dumps(INSTRUCTIONS), "torch": torch.__version__,
            "seed": str(args.seed)}
    for name, spec in dirs.items():
        d = args.out / name
        d.mkdir(parents=True, exist_ok=True)
        cfg_json = spec["config"]
        cfg = cfg_json.get("text_config", cfg_json)
        (d / "config.json").write_text(json.dumps(cfg_json, indent=2) + "\n")
        (d / "tokenizer.json").write_text(json.dumps(tok_json, ensure_ascii=False) + "\n")
        tensors = random_text_weights(gen, vocab, cfg["num_hidden_layers"])
        stored = {k: v.to(spec["dtype"]).contiguous() for k, v in tensors.items()}
        if spec["extra"]:  # a few CLIPModel tensors outside the text model
            stored["text_projection.weight"] = torch.randn(16, HIDDEN, generator=gen).to(spec["dtype"])
            stored["logit_scale"] = torch.tensor(2.6592).to(spec["dtype"])
            stored["vision_model.embeddings.class_embedding"] = torch.randn(16, generator=gen).to(spec["dtype"])
        save_file(stored, str(d / "model.safetensors"), metadata={"format": "pt"})
        # The reference uses the weights as stored (f16-rounded for the f16 directory).
        tensors = {k: v.double() for k, v in stored.items() if k.startswith("text_model.")}
        tokenizer = Tokenizer.from_file(str(d / "tokenizer.json"))
        for i, text in enumerate(INSTRUCTIONS):
            ids = model_ids(tokenizer, text, cfg["eos_token_id"])
            out[f"{name}.ids.{i}"] = torch.tensor(ids, dtype=torch.int32)
            out[f"{name}.hidden.{i}"] = reference_forward(tensors, cfg, ids).float()
            out[f"{name}.nomask.{i}"] = reference_forward(tensors, cfg, ids, causal=False).float()
        hf = hf_check(d, tensors, cfg, tokenizer, cfg["eos_token_id"])
        meta[f"{name}.hf_max_abs_diff"] = "n/a" if hf is None else f"{hf:.3e}"
        print(f"{name}: transformers CLIPTextModel vs reference: max abs diff "
              f"{meta[f'{name}.hf_max_abs_diff']}")
        if hf is not None and hf > 1e-5:
            print(f"{name}: the reference disagrees with transformers", file=sys.stderr)
            return 1
    save_file(out, str(args.out / "clip_reference.safetensors"), metadata=meta)
    print(f"wrote {args.out}/clip_reference.safetensors ({len(out)} tensors)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
