"""Training-step time, fp32 against bf16 autocast, side by side in one process.

    PYTHONPATH=scripts .venv/bin/python -m pdfactor_train.bench_step --data DATASET [--preset micro]

Times the whole optimisation step the trainer runs (augmented batch collated beforehand, encoder
once, ``--k`` noise levels, BCE heads, backward, AdamW) for each precision in turn, several
rounds interleaved so that a noisy machine hurts both alike, and prints the medians and their
ratio. It runs on the CPU; use it to choose ``train --precision`` for a CPU run: bf16 pays where
the CPU has AMX / AVX-512-BF16 and can be slower elsewhere.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np
import torch

from .config import ModelConfig
from .data import Augment, KeyframeDataset, augment_sample, collate
from .loss import Targets, batch_loss
from .model import PDFactor
from .schedule import alphas_cumprod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset directory (pdfactor extract --out)")
    ap.add_argument("--preset", default="micro")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--k", type=int, default=32)
    ap.add_argument("--steps", type=int, default=6, help="timed steps per precision per round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = all cores)")
    a = ap.parse_args(argv)
    if a.threads > 0:
        torch.set_num_threads(a.threads)
    ds = KeyframeDataset(a.data)
    cfg = ModelConfig.by_name(a.preset)
    torch.manual_seed(0)
    model = PDFactor(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-5)
    ab = alphas_cumprod(cfg.diffusion)
    rng = np.random.default_rng(0)
    aug = Augment(0.125, 45.0, 0.04)
    batches = [collate(ds, [augment_sample(ds, ds.samples[i], aug, rng) for i in rng.integers(0, len(ds), a.batch)])
               for _ in range(a.steps)]

    def step(b, precision: str) -> None:
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()
        with ctx:
            out = batch_loss(model, b.cloud, b.lang, b.proprio, Targets(b.action, b.open, b.collision), a.k,
                             lang_len=b.lang_len, generator=torch.Generator().manual_seed(0), ab=ab)
        opt.zero_grad(set_to_none=True)
        out.total.backward()
        opt.step()

    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for _ in range(a.rounds):
        for precision, ts in times.items():
            step(batches[0], precision)  # warm-up (oneDNN primitives per precision)
            for b in batches:
                t0 = time.perf_counter()
                step(b, precision)
                ts.append(time.perf_counter() - t0)
    med = {p: float(np.median(ts)) for p, ts in times.items()}
    print(f"{cfg.name}, batch {a.batch}, K {a.k}, {torch.get_num_threads()} threads, "
          f"{a.rounds}×{a.steps} steps each")
    for p, m in med.items():
        print(f"  {p}: median {m:.3f} s/step")
    print(f"  fp32 / bf16 = {med['fp32'] / med['bf16']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
