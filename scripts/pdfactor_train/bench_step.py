"""Training-step time, fp32 against bf16 autocast, side by side in one process.

    .venv/bin/python -m pdfactor_train.bench_step --data DATASET [--preset micro]

Times :meth:`pdfactor_train.train.Trainer.train_step` itself (batch drawn and augmented, encoder
once, ``--k`` noise levels, BCE heads, backward, clipping, AdamW, schedule) for a trainer per
precision, several rounds interleaved so that a noisy machine hurts both alike, and prints the
medians and their ratio. Nothing is written. It runs on the CPU; use it to choose
``train --precision`` for a CPU run: bf16 pays where the CPU has AMX / AVX-512-BF16 and can be
slower elsewhere.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from .train import Trainer, parse_args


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
    trainers = {
        p: Trainer(parse_args(["--data", a.data, "--val-fraction", "0", "--out", "(not written)", "--preset", a.preset,
                               "--batch", str(a.batch), "--k", str(a.k), "--threads", str(a.threads),
                               "--device", "cpu", "--precision", p]))
        for p in ("fp32", "bf16")
    }
    times: dict[str, list[float]] = {p: [] for p in trainers}
    for _ in range(a.rounds):
        for p, tr in trainers.items():
            tr.train_step()  # warm-up (oneDNN primitives per precision)
            for _ in range(a.steps):
                t0 = time.perf_counter()
                tr.train_step()
                times[p].append(time.perf_counter() - t0)
    med = {p: float(np.median(ts)) for p, ts in times.items()}
    tr = trainers["fp32"]
    print(f"{tr.model.cfg.name}, batch {a.batch}, K {a.k}, {torch.get_num_threads()} threads, "
          f"{len(tr.train_ds)} samples, {a.rounds}×{a.steps} steps each")
    for p, m in med.items():
        print(f"  {p}: median {m:.3f} s/step")
    print(f"  fp32 / bf16 = {med['fp32'] / med['bf16']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
