"""Weights files in the layout the Rust model loads (src/core/model/weights.rs).

One safetensors file, every tensor F32, names and shapes of :func:`model.tensor_specs`, metadata
``format = "pdfactor-v1"`` and ``pdfactor_config`` = the model config JSON; a second stage of
PDFactor-2 also ``pdfactor_zoom``, its zoom factor (src/core/model/zoom.rs).

    python -m pdfactor_train.export --preset micro --seed 0 --out models/random_micro.safetensors
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from .config import ModelConfig
from .model import PDFactor, tensor_specs

FORMAT_TAG = "pdfactor-v1"
CONFIG_KEY = "pdfactor_config"
ZOOM_KEY = "pdfactor_zoom"


def state_tensors(model: PDFactor) -> dict[str, torch.Tensor]:
    """The model's parameters as contiguous CPU float32 tensors, checked against the contract."""
    specs = tensor_specs(model.cfg)
    sd = {k: v for k, v in model.state_dict().items()}
    want = {n: s for n, s in specs}
    missing = [n for n in want if n not in sd]
    extra = [n for n in sd if n not in want]
    if missing or extra:
        raise ValueError(f"state_dict does not match the weights contract: missing {missing}, unexpected {extra}")
    out = {}
    for name, shape in specs:
        t = sd[name].detach().to(device="cpu", dtype=torch.float32).contiguous()
        if list(t.shape) != shape:
            raise ValueError(f"tensor {name}: shape {list(t.shape)}, contract says {shape}")
        if not torch.isfinite(t).all():
            raise ValueError(f"tensor {name}: non-finite values")
        out[name] = t
    return out


def export_safetensors(model: PDFactor, path: str | Path, zoom: float | None = None) -> None:
    """Writes ``model`` for the Rust loader; ``zoom``: as a second stage of this factor."""
    tensors = state_tensors(model)
    meta = {"format": FORMAT_TAG, CONFIG_KEY: model.cfg.to_json()}
    if zoom is not None:
        meta[ZOOM_KEY] = repr(float(zoom))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=meta)


def read_zoom(path: str | Path) -> float | None:
    """A second stage's zoom factor (``None`` for a first stage)."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    return float(meta[ZOOM_KEY]) if ZOOM_KEY in meta else None


def read_config(path: str | Path) -> ModelConfig:
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if meta.get("format", FORMAT_TAG) != FORMAT_TAG:
        raise ValueError(f"{path}: format tag {meta.get('format')!r}, expected {FORMAT_TAG!r}")
    if CONFIG_KEY not in meta:
        raise ValueError(f"{path}: metadata lacks {CONFIG_KEY!r}")
    return ModelConfig.from_json(meta[CONFIG_KEY])


def load_safetensors(path: str | Path, map_location: str = "cpu") -> PDFactor:
    """Reads a weights file (written by this module or by Rust's ``Params::save``)."""
    cfg = read_config(path)
    model = PDFactor(cfg)
    specs = dict(tensor_specs(cfg))
    with safe_open(str(path), framework="pt", device=map_location) as f:
        names = set(f.keys())
        extra = sorted(names - set(specs))
        if extra:
            raise ValueError(f"{path}: unexpected tensor {extra[0]} ({len(extra)} unexpected in all)")
        sd = {}
        for name, shape in specs.items():
            if name not in names:
                raise ValueError(f"{path}: tensor {name} missing (expected shape {shape})")
            t = f.get_tensor(name)
            if list(t.shape) != shape:
                raise ValueError(f"{path}: tensor {name} has shape {list(t.shape)}, expected {shape}")
            sd[name] = t
    model.load_state_dict(sd)
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--preset", help="micro, tiny, small or base")
    src.add_argument("--config", help="model config JSON file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    cfg = ModelConfig.by_name(a.preset) if a.preset else ModelConfig.from_json(Path(a.config).read_text())
    g = torch.Generator().manual_seed(a.seed)
    model = PDFactor(cfg)
    model.reset_parameters(generator=g)
    export_safetensors(model, a.out)
    n = sum(p.numel() for p in model.parameters())
    print(json.dumps({"out": a.out, "config": cfg.name, "params": n}))


if __name__ == "__main__":
    main()
