"""Train PDFactor on keyframes extracted by ``pdfactor extract`` and export weights for the node.

    .venv/bin/python -m pdfactor_train.train --data DATASET --out runs/micro \\
        [--val VAL_DATASET | --val-fraction 0.1] --preset micro --steps 6000 --export models/micro.safetensors

(scripts/setup.sh installs pdfactor_train into .venv.) What it does, per step: a batch of keyframes (drawn with
replacement by a seeded generator; uniformly, or each task equally often with
``--balance task``), the SE(3) augmentation of :mod:`.data`, one encoder pass, the
DDPM loss at ``K`` noise levels plus the BCE heads (:mod:`.loss`), AdamW with linear warm-up and
cosine decay, gradient clipping. Every ``--eval-every`` steps: held-out keyframes are sampled as
the node samples them (DDIM, densest of ``--val-candidates``) and translation error (cm), rotation
error (deg), gripper and collision accuracy are printed and logged.

Outputs under ``--out``: ``metrics.csv`` (every step), ``val.csv`` (each evaluation),
``loss.png`` (curves), ``checkpoint.pt`` (model, optimiser, schedule, every RNG; written
atomically every ``--ckpt-every`` steps and at the end), ``args.json``. ``--resume`` continues
from ``checkpoint.pt`` and reproduces the uninterrupted run's loss curve (same device and thread
count). ``--export`` writes the final weights in the Rust layout (src/core/model/weights.rs).

Second stage of PDFactor-2 (``--zoom Z``, the node's ``policy.fine_weights``): every training and
validation keyframe is seen zoomed in ``Z`` times about its target plus ``U(±--zoom-jitter-m)``
per axis (:func:`.data.zoom_sample`; validation draws its centres once, seeded); keyframes whose
view holds no point are left out. Validation errors are then in base-frame metres (the view's
divided by ``Z``), and the export carries the factor.

Multi-GPU: launch with ``torchrun --nproc-per-node N -m pdfactor_train.train ...``; each rank
draws its own batches (seed + rank), gradients are averaged by DDP, rank 0 logs and saves.
"""

from __future__ import annotations

import argparse
import copy
import csv
from collections import Counter
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from torch import nn

from .config import ModelConfig
from .data import (Augment, KeyframeDataset, augment_sample, calibration_error_sample, collate, jittered_zoom,
                   split_episodes)
from .export import export_safetensors, load_safetensors
from .loss import LossWeights, Targets, batch_loss
from .model import PDFactor
from .plot import plot_curves
from .sample import ddim_sample, density, rot6d_to_matrix, rotation_error_deg
from .schedule import alphas_cumprod

CKPT = "checkpoint.pt"
#: What a checkpoint written before an option existed ran with.
CKPT_ARG_DEFAULTS = {"precision": "fp32", "balance": "sample", "task_weight": [], "keyframe_weight": [],
                     "keyframes": None, "w_translation": 1.0, "zoom": 0.0, "zoom_jitter_m": 0.04,
                     "aug_calib_m": 0.0, "aug_calib_deg": 0.0}
#: Seed of the validation views' centres (``--zoom``).
VAL_ZOOM_SEED = 12345
#: Draws of a batch's keyframes before a second stage's training gives up on empty views.
MAX_BATCH_DRAWS = 100


def parse_task_weights(items: list[str]) -> dict[str, float]:
    """``["stack_blocks=2", ...]`` (``--task-weight``) → ``{"stack_blocks": 2.0}``."""
    out: dict[str, float] = {}
    for item in items:
        task, sep, w = item.partition("=")
        try:
            weight = float(w)
        except ValueError:
            weight = float("nan")
        if not sep or not task or not (weight > 0 and math.isfinite(weight)):
            raise ValueError(f"--task-weight {item!r}: expected TASK=W with W a positive number")
        if task in out:
            raise ValueError(f"--task-weight {item!r}: {task} is weighted twice")
        out[task] = weight
    return out


def parse_keyframe_weights(items: list[str]) -> dict[tuple[str, int], float]:
    """``["stack_three:9=3", ...]`` (``--keyframe-weight``) → ``{("stack_three", 9): 3.0}``."""
    out: dict[tuple[str, int], float] = {}
    for item in items:
        name, sep, w = item.partition("=")
        task, colon, index = name.rpartition(":")
        try:
            weight, kf = float(w), int(index)
        except ValueError:
            weight, kf = float("nan"), -1
        if not sep or not colon or not task or kf < 0 or not (weight > 0 and math.isfinite(weight)):
            raise ValueError(f"--keyframe-weight {item!r}: expected TASK:I=W with I a keyframe index ≥ 0 "
                             "and W a positive number")
        if (task, kf) in out:
            raise ValueError(f"--keyframe-weight {item!r}: {task}:{kf} is weighted twice")
        out[(task, kf)] = weight
    return out


def parse_keyframes(text: str) -> list[int]:
    """``"0,3"`` (``--keyframes``) → ``[0, 3]``: distinct indices ≥ 0, sorted."""
    try:
        ks = [int(k) for k in text.split(",")]
    except ValueError:
        ks = []
    if not ks or any(k < 0 for k in ks) or len(set(ks)) != len(ks):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected distinct keyframe indices ≥ 0, comma-separated (e.g. 0,3)")
    return sorted(ks)


def sample_probabilities(ds: KeyframeDataset, balance: str, task_weights: Optional[dict[str, float]] = None,
                         keyframe_weights: Optional[dict[tuple[str, int], float]] = None) -> Optional[np.ndarray]:
    """Per-keyframe draw probabilities for ``--balance``: None for uniform over keyframes; for
    ``task``, a task's share of the draws is its weight (``--task-weight``, default 1) over the
    sum of the weights, spread over its keyframes in proportion to their keyframe weights
    (``--keyframe-weight``, default 1: evenly); the task read from the bag name. A keyframe
    weight moves draws between a task's keyframe indices, not between tasks."""
    task_weights = task_weights or {}
    keyframe_weights = keyframe_weights or {}
    if balance == "sample":
        if task_weights or keyframe_weights:
            raise ValueError("--task-weight and --keyframe-weight need --balance task")
        return None
    if balance != "task":
        raise ValueError(f"--balance {balance!r}: expected sample or task")
    tasks = [ds.task_of(s) for s in ds.samples]
    counts = Counter(tasks)
    unknown = sorted(set(task_weights) - set(counts))
    if unknown:
        raise ValueError(f"--task-weight names tasks without training keyframes: {', '.join(unknown)} "
                         f"(the data has {', '.join(sorted(counts))})")
    present = {(t, s.keyframe) for t, s in zip(tasks, ds.samples)}
    missing = sorted(f"{t}:{k}" for t, k in set(keyframe_weights) - present)
    if missing:
        raise ValueError(f"--keyframe-weight names keyframes the training data does not hold: {', '.join(missing)}")
    kw = np.array([keyframe_weights.get((t, s.keyframe), 1.0) for t, s in zip(tasks, ds.samples)])
    task_kw = Counter()
    for t, w in zip(tasks, kw):
        task_kw[t] += w
    p = np.array([task_weights.get(t, 1.0) * w / task_kw[t] for t, w in zip(tasks, kw)])
    return p / p.sum()


@torch.no_grad()
def sample_best(model: PDFactor, ds: KeyframeDataset, b, candidates: int, steps: int, gen: torch.Generator):
    """The node's choice for each observation of batch ``b``: DDIM ``steps`` steps, the densest of
    ``candidates`` within 3 cm. Returns the encoder output, the chosen normalised actions
    ``[B, 9]`` and their translations in metres ``[B, 3]``."""
    scale = torch.from_numpy((ds.scene_max - ds.scene_min) * 0.5).to(b.action.device)
    lo = torch.from_numpy(ds.scene_min).to(b.action.device)
    enc = model.encode(b.cloud, b.lang, b.proprio, lang_len=b.lang_len)
    x = ddim_sample(model, enc.field, candidates, steps, generator=gen)
    pos = lo + (x[..., :3] + 1.0) * scale  # metres
    best = density(pos, 0.03).argmax(dim=1)
    pick = x[torch.arange(x.shape[0]), best]
    return enc, pick, lo + (pick[:, :3] + 1.0) * scale


@torch.no_grad()
def score_keyframes(model: PDFactor, ds: KeyframeDataset, candidates: int, steps: int, device,
                    seed: int = 12345, zoom: float = 0.0) -> dict[str, torch.Tensor]:
    """Every sample of ``ds`` drawn as the node draws it (:func:`sample_best`) and scored against
    its target, in dataset order: ``trans_cm``, ``rot_deg``, ``open_ok``, ``collision_ok`` (1.0
    where the head's side is right). ``zoom``: the samples are second-stage views of this factor
    (translation errors are divided by it, back to base-frame centimetres)."""
    gen = torch.Generator().manual_seed(seed)
    te, re, oa, ca = [], [], [], []
    for start in range(0, len(ds), 16):
        b = collate(ds, ds.samples[start:start + 16]).to(device)
        enc, pick, p_m = sample_best(model, ds, b, candidates, steps, gen)
        te.append((p_m - b.target_position).norm(dim=-1) * 100.0 / (zoom if zoom > 0 else 1.0))
        re.append(rotation_error_deg(rot6d_to_matrix(pick[:, 3:]), rot6d_to_matrix(b.action[:, 3:])))
        z = model.sample_field(enc.field, pick[:, None, :3])[:, 0]
        lo_open, lo_coll = model.heads(z)
        oa.append(((lo_open > 0).float() == b.open).float())
        ca.append(((lo_coll > 0).float() == b.collision).float())
    return {"trans_cm": torch.cat(te), "rot_deg": torch.cat(re), "open_ok": torch.cat(oa),
            "collision_ok": torch.cat(ca)}


def lr_factor(step: int, warmup: int, total: int, floor: float) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine from 1 to ``floor`` at ``total``."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(1, total - warmup)
    p = min(1.0, (step - warmup) / span)
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * p))


def schedule_steps(args: argparse.Namespace) -> int:
    """Steps the LR schedule spans: ``--schedule-steps``, or ``--steps`` without it."""
    return args.steps if args.schedule_steps is None else args.schedule_steps


def parse_args(argv: Optional[list[str]] = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset directory written by `pdfactor extract`")
    ap.add_argument("--val", help="held-out dataset directory (default: --val-fraction of --data's episodes)")
    ap.add_argument("--val-fraction", type=float, default=0.1,
                    help="episodes per task held out when --val is not given")
    ap.add_argument("--out", required=True, help="run directory (metrics, checkpoint, plots)")
    ap.add_argument("--preset", default="micro", help="micro, tiny, small or base")
    ap.add_argument("--config", help="model config JSON instead of --preset")
    ap.add_argument("--steps", type=int, default=6000)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--k", type=int, default=8, help="noise levels per keyframe (one encoder pass)")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--lr-floor", type=float, default=0.02, help="final LR as a fraction of --lr")
    ap.add_argument("--schedule-steps", type=int,
                    help="length of the warm-up + cosine LR schedule (default --steps); longer than --steps "
                         "stops a longer run's schedule early, e.g. where its validation has levelled off")
    ap.add_argument("--warmup", type=int, default=300)
    ap.add_argument("--weight-decay", type=float, default=0.01)
    ap.add_argument("--grad-clip", type=float, default=1.0)
    ap.add_argument("--w-pose", type=float, default=1.0)
    ap.add_argument("--w-open", type=float, default=1.0)
    ap.add_argument("--w-collision", type=float, default=1.0)
    ap.add_argument("--w-translation", type=float, default=1.0,
                    help="weight of each translation number relative to a rotation number in the pose loss")
    ap.add_argument("--aug-shift", type=float, default=0.125, help="translation augmentation, ± metres per axis")
    ap.add_argument("--aug-shift-z", type=float, default=0.04, help="vertical translation augmentation, ± metres")
    ap.add_argument("--aug-yaw", type=float, default=45.0, help="yaw augmentation, ± degrees")
    ap.add_argument("--aug-calib-m", type=float, default=0.0,
                    help="calibration-error augmentation: the cloud alone shifted up to this many metres "
                         "(the TCP and target stay; 0 = off)")
    ap.add_argument("--aug-calib-deg", type=float, default=0.0,
                    help="calibration-error augmentation: the cloud alone rotated up to this many degrees "
                         "about the scene centre (0 = off)")
    ap.add_argument("--balance", choices=("sample", "task"), default="sample",
                    help="sample: every keyframe equally likely in a batch; task: every task equally likely "
                         "(then a keyframe of it), so a task with few or short episodes keeps its share")
    ap.add_argument("--task-weight", action="append", default=[], metavar="TASK=W",
                    help="with --balance task: TASK gets W times the share of a task of weight 1 "
                         "(repeatable; e.g. stack_blocks=2 to draw a hard task more often)")
    ap.add_argument("--keyframe-weight", action="append", default=[], metavar="TASK:I=W",
                    help="with --balance task: the samples observed at keyframe index I of TASK get W times "
                         "the share of one of TASK's keyframes of weight 1, within TASK's share (repeatable; "
                         "e.g. stack_three:9=3 for a keyframe the policy fits worst)")
    ap.add_argument("--keyframes", type=parse_keyframes, metavar="I,J,...",
                    help="train and validate only on the samples observed at these keyframe indices "
                         "(0 = an episode's first observation); e.g. the ones that must find a named object")
    ap.add_argument("--zoom", type=float, default=0.0,
                    help="train a second stage of PDFactor-2 seeing the scene this many times closer (0 = first stage)")
    ap.add_argument("--zoom-jitter-m", type=float, default=0.04,
                    help="with --zoom: the view's centre is the target plus U(±this) metres per axis")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-every", type=int, default=500)
    ap.add_argument("--val-candidates", type=int, default=32)
    ap.add_argument("--val-steps", type=int, default=10, help="DDIM steps in validation")
    ap.add_argument("--ckpt-every", type=int, default=250)
    ap.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    ap.add_argument("--init", help="start from these weights (safetensors, e.g. an earlier run's export) with a fresh "
                                   "optimiser and schedule, instead of the seeded initialisation")
    ap.add_argument("--stop-after", type=int, help="stop (with a checkpoint) after this many steps of this invocation")
    ap.add_argument("--time-limit-min", type=float, help="stop (with a checkpoint and export) after this many minutes")
    ap.add_argument("--export", help="write the final weights here (safetensors, Rust layout)")
    ap.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = all cores)")
    ap.add_argument("--precision", choices=("fp32", "bf16"), default="fp32",
                    help="bf16: the training forward under bfloat16 autocast (weights, optimiser, validation "
                         "and export stay fp32); faster on CPUs with AMX/AVX-512-BF16 and on CUDA")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    if not args.w_translation > 0.0:
        ap.error(f"--w-translation must be > 0, got {args.w_translation}")
    if not (0.0 <= args.aug_calib_m <= 0.1 and 0.0 <= args.aug_calib_deg <= 10.0):
        ap.error(f"--aug-calib-m {args.aug_calib_m} / --aug-calib-deg {args.aug_calib_deg}: a calibration "
                 "error lies in 0..0.1 m and 0..10 degrees")
    if args.schedule_steps is not None and args.schedule_steps < args.steps:
        ap.error(f"--schedule-steps ({args.schedule_steps}) must be at least --steps ({args.steps})")
    return args


class Trainer:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.rank = int(os.environ.get("RANK", "0"))
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.main = self.rank == 0
        self.out = Path(args.out)
        if args.threads > 0:
            torch.set_num_threads(args.threads)
        self.device = self._device(args.device)
        if self.world > 1:
            backend = "nccl" if self.device.type == "cuda" else "gloo"
            if self.device.type == "cuda":
                torch.cuda.set_device(self.device)  # the collectives on Python objects use the current device
            torch.distributed.init_process_group(backend)

        cfg = ModelConfig.from_json(Path(args.config).read_text()) if args.config else ModelConfig.by_name(args.preset)
        kfs = set(args.keyframes) if args.keyframes else None
        if args.val:
            self.train_ds = KeyframeDataset(args.data, keyframes=kfs)
            self.val_ds = KeyframeDataset(args.val, keyframes=kfs)
        else:
            probe = KeyframeDataset(args.data)
            train_eps, val_eps = split_episodes(probe.episode_names, args.val_fraction, args.seed)
            self.train_ds = KeyframeDataset(args.data, train_eps, kfs)
            self.val_ds = KeyframeDataset(args.data, val_eps, kfs) if val_eps else None
        if self.val_ds is not None and not (np.allclose(self.val_ds.scene_min, self.train_ds.scene_min)
                                            and np.allclose(self.val_ds.scene_max, self.train_ds.scene_max)):
            raise ValueError("training and validation datasets were extracted with different scene bounds")
        if self.train_ds.manifest["lang_dim"] != cfg.lang_dim:
            raise ValueError(f"dataset language features are {self.train_ds.manifest['lang_dim']} wide, "
                             f"the model expects {cfg.lang_dim}")

        torch.manual_seed(args.seed)
        self.model = PDFactor(cfg)
        self.model.reset_parameters(generator=torch.Generator().manual_seed(args.seed))
        if args.init:
            init = load_safetensors(args.init)
            if init.cfg.to_json() != cfg.to_json():
                raise ValueError(f"--init {args.init}: its model config differs from this run's")
            self.model.load_state_dict(init.state_dict())
        self.model.to(self.device)
        self.net: nn.Module = self.model
        if self.world > 1:
            ids = [self.device.index] if self.device.type == "cuda" else None
            # Organized clouds leave the per-point MLP unused (and unorganized ones the convs). Not
            # static_graph=True: with this module's forward it skipped the gradient all-reduce
            # altogether (each rank trained alone, faster and worse); save_checkpoint now checks.
            self.net = nn.parallel.DistributedDataParallel(TrainLoss(self.model), device_ids=ids,
                                                           find_unused_parameters=True)
        decay, no_decay = [], []
        for n, p in self.model.named_parameters():
            (no_decay if p.dim() < 2 or n == "plane_embed" else decay).append(p)
        self.opt = torch.optim.AdamW([{"params": decay, "weight_decay": args.weight_decay},
                                      {"params": no_decay, "weight_decay": 0.0}], lr=args.lr)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: lr_factor(s, args.warmup, schedule_steps(args), args.lr_floor))
        self.draw_p = sample_probabilities(self.train_ds, args.balance, parse_task_weights(args.task_weight),
                                           parse_keyframe_weights(args.keyframe_weight))
        self.rng = np.random.default_rng([args.seed, self.rank])
        self.gen = torch.Generator().manual_seed(args.seed * 1000 + self.rank)
        self.ab = alphas_cumprod(cfg.diffusion)
        self.aug = Augment(args.aug_shift, args.aug_yaw, args.aug_shift_z)
        self.weights = LossWeights(args.w_pose, args.w_open, args.w_collision, args.w_translation)
        self.step = 0
        self.elapsed_s = 0.0
        if args.zoom:
            if not 1.5 <= args.zoom <= 16.0:
                raise ValueError(f"--zoom {args.zoom}: a second stage's factor lies in 1.5..16")
            if self.val_ds is not None:
                self.val_ds = zoomed_dataset(self.val_ds, args.zoom, args.zoom_jitter_m,
                                             np.random.default_rng(VAL_ZOOM_SEED))

    @staticmethod
    def _device(name: str) -> torch.device:
        if name == "auto":
            if torch.cuda.is_available():
                return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            return torch.device("cpu")
        return torch.device(name)

    # ---- checkpoints ---------------------------------------------------------------------------
    def rank_random_states(self) -> list[dict]:
        """Every rank's random state (batch draws, noise, augmentation), rank order. Collective
        when ``world > 1``: all ranks call it at the same step."""
        mine = {"rng": self.rng.bit_generator.state, "gen": self.gen.get_state(), "torch_rng": torch.get_rng_state()}
        if self.world == 1:
            return [mine]
        states: list = [None] * self.world
        torch.distributed.all_gather_object(states, mine)
        return states

    def check_ranks_agree(self) -> None:
        """Raises when the ranks' weights differ: DDP averages every step's gradients, so they can
        only differ when that averaging did not happen (each rank then trains on its own
        batches alone, and the export is rank 0's). Collective when ``world > 1``."""
        if self.world == 1:
            return
        with torch.no_grad():
            flat = torch.cat([p.detach().flatten().double() for p in self.model.parameters()])
            # A weighted sum, so that weights swapped between positions also show.
            mark = torch.stack([flat.sum(), (flat * torch.linspace(1.0, 2.0, flat.numel(), dtype=flat.dtype,
                                                                   device=flat.device)).sum()])
        marks = [torch.zeros_like(mark) for _ in range(self.world)]
        torch.distributed.all_gather(marks, mark)
        if any(not torch.allclose(m, marks[0], rtol=1e-9, atol=1e-9) for m in marks[1:]):
            raise RuntimeError(f"step {self.step}: the {self.world} ranks' weights differ "
                               f"({[m.tolist() for m in marks]}): gradients were not averaged across ranks")

    def save_checkpoint(self) -> None:
        """Collective when ``world > 1`` (every rank's random state goes in, the ranks' weights are
        checked to agree); rank 0 writes."""
        self.check_ranks_agree()
        ranks = self.rank_random_states()
        if not self.main:
            return
        state = {
            "step": self.step, "elapsed_s": self.elapsed_s, "model": self.model.state_dict(),
            "opt": self.opt.state_dict(), "sched": self.sched.state_dict(),
            "ranks": ranks, "config": self.model.cfg.to_json(), "args": vars(self.args),
        }
        tmp = self.out / (CKPT + ".tmp")
        torch.save(state, tmp)
        os.replace(tmp, self.out / CKPT)

    def load_checkpoint(self) -> None:
        path = self.out / CKPT
        if not path.is_file():
            raise FileNotFoundError(f"--resume: {path} does not exist")
        state = torch.load(path, map_location=self.device, weights_only=False)
        if state["config"] != self.model.cfg.to_json():
            raise ValueError(f"{path}: checkpoint was trained with another model config")
        for key in ("data", "steps", "batch", "k", "lr", "warmup", "seed", "aug_shift", "aug_shift_z", "aug_yaw",
                    "init", "precision", "balance", "task_weight", "keyframe_weight", "keyframes", "w_translation",
                    "schedule_steps", "zoom", "zoom_jitter_m", "aug_calib_m", "aug_calib_deg"):
            was = state["args"].get(key, CKPT_ARG_DEFAULTS.get(key))
            if was != getattr(self.args, key):
                raise ValueError(f"{path}: --{key.replace('_', '-')} was {was!r} in the "
                                 f"checkpointed run, now {getattr(self.args, key)!r}")
        self.model.load_state_dict(state["model"])
        self.opt.load_state_dict(state["opt"])
        self.sched.load_state_dict(state["sched"])
        self.step = state["step"]
        ranks = state.get("ranks", [state])  # checkpoints before "ranks" hold rank 0's state at the top
        if len(ranks) == self.world:
            mine = ranks[self.rank]
            self.rng.bit_generator.state = mine["rng"]
            self.gen.set_state(mine["gen"])
            torch.set_rng_state(mine["torch_rng"])
        else:
            # Another number of ranks than the checkpointed run: fresh streams per rank and step
            # (the same on every rerun), so that no two ranks draw the same batches.
            if self.main:
                print(f"{path}: saved with {len(ranks)} rank(s), resumed with {self.world}: "
                      "new random streams from here", flush=True)
            self.rng = np.random.default_rng([self.args.seed, self.rank, self.step])
            self.gen = torch.Generator().manual_seed(self.args.seed * 1000 + self.rank + 7919 * self.step)
            torch.manual_seed(self.args.seed * 1000 + self.rank + 7919 * self.step)
        self.elapsed_s = state["elapsed_s"]

    def agreed(self, decision: bool) -> bool:
        """Rank 0's ``decision``, on every rank: each rank's own clock would stop them at different
        steps, and a rank that trains on alone waits forever for the others' gradients."""
        if self.world == 1:
            return decision
        flag = torch.tensor([int(decision)], device=self.device)
        torch.distributed.broadcast(flag, 0)
        return bool(flag.item())

    # ---- one step ---------------------------------------------------------------------------
    def draw_indices(self) -> np.ndarray:
        """The training keyframes of the next batch (with replacement, by ``--balance``)."""
        if self.draw_p is None:
            return self.rng.integers(0, len(self.train_ds), size=self.args.batch)
        return self.rng.choice(len(self.train_ds), size=self.args.batch, p=self.draw_p)

    def next_batch(self):
        samples: list = []
        for _ in range(MAX_BATCH_DRAWS):
            for i in self.draw_indices()[:self.args.batch - len(samples)]:
                s = augment_sample(self.train_ds, self.train_ds.samples[i], self.aug, self.rng)
                s = calibration_error_sample(self.train_ds, s, self.args.aug_calib_m, self.args.aug_calib_deg,
                                             self.rng)
                if self.args.zoom:
                    s = jittered_zoom(self.train_ds, s, self.args.zoom, self.args.zoom_jitter_m, self.rng)
                if s is not None:
                    samples.append(s)
            if len(samples) == self.args.batch:
                return collate(self.train_ds, samples).to(self.device)
        raise ValueError(f"--zoom {self.args.zoom}: {MAX_BATCH_DRAWS} draws left {len(samples)} of "
                         f"{self.args.batch} keyframes with a point in their view")

    def train_step(self) -> dict[str, float]:
        self.net.train()
        b = self.next_batch()
        targets = Targets(b.action, b.open, b.collision)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.args.precision == "bf16"):
            out = self._loss(b, targets)
        self.opt.zero_grad(set_to_none=True)
        out.total.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.args.grad_clip)
        self.opt.step()
        self.sched.step()
        return {"loss": out.total.item(), "pose": out.pose.item(), "open": out.open.item(),
                "collision": out.collision.item(), "grad_norm": float(gnorm)}

    def _loss(self, b, targets):
        if self.world > 1:
            # DDP hooks the module's forward; route the whole loss through it.
            return self.net(b, targets, self.args.k, self.weights, self.gen, self.ab)
        return batch_loss(self.model, b.cloud, b.lang, b.proprio, targets, self.args.k, lang_len=b.lang_len,
                          weights=self.weights, generator=self.gen, ab=self.ab)

    # ---- validation -------------------------------------------------------------------------
    def validate(self) -> dict[str, float]:
        """Samples every held-out keyframe as the node would and scores the densest candidate."""
        self.model.eval()
        sc = score_keyframes(self.model, self.val_ds, self.args.val_candidates, self.args.val_steps, self.device,
                             zoom=self.args.zoom)
        te, re = sc["trans_cm"], sc["rot_deg"]
        return {"trans_cm_mean": te.mean().item(), "trans_cm_median": te.median().item(),
                "trans_within_2cm": (te < 2.0).float().mean().item(),
                "rot_deg_mean": re.mean().item(), "rot_deg_median": re.median().item(),
                "open_acc": sc["open_ok"].mean().item(), "collision_acc": sc["collision_ok"].mean().item(),
                "samples": int(te.numel())}

    # ---- loop -------------------------------------------------------------------------------
    def run(self) -> None:
        a = self.args
        if self.main:
            self.out.mkdir(parents=True, exist_ok=True)
        if a.resume:
            self.load_checkpoint()
        elif self.main and (self.out / CKPT).exists():
            raise FileExistsError(f"{self.out / CKPT} exists: pass --resume to continue, or another --out")
        if self.main:
            (self.out / "args.json").write_text(json.dumps(vars(a), indent=2))
            n = sum(p.numel() for p in self.model.parameters())
            print(f"model {self.model.cfg.name}: {n / 1e6:.2f} M parameters on {self.device}; "
                  f"{len(self.train_ds)} training keyframes"
                  + (f", {len(self.val_ds)} held out" if self.val_ds else ""), flush=True)
        if a.resume and self.main:
            # Rows logged after the checkpoint (a crash between checkpoints) are redone: drop them.
            for name in ("metrics.csv", "val.csv"):
                truncate_log(self.out / name, self.step)
        mode = "a" if a.resume else "w"
        mfile = open(self.out / "metrics.csv", mode, newline="") if self.main else None
        vfile = open(self.out / "val.csv", mode, newline="") if self.main else None
        mw = csv.writer(mfile) if mfile else None
        vw = None
        if mw and not a.resume:
            mw.writerow(["step", "lr", "loss", "pose", "open", "collision", "grad_norm", "elapsed_s"])
        bar = None
        if self.main and not a.no_progress:
            from tqdm import tqdm
            bar = tqdm(total=a.steps, initial=self.step, dynamic_ncols=True, file=sys.stdout)
        start_step, t0, t_prev = self.step, time.monotonic(), self.elapsed_s
        ema = None
        stopped = "steps"
        while self.step < a.steps:
            lr = self.opt.param_groups[0]["lr"]
            m = self.train_step()
            self.step += 1
            self.elapsed_s = t_prev + time.monotonic() - t0
            ema = m["loss"] if ema is None else 0.98 * ema + 0.02 * m["loss"]
            if mw:
                mw.writerow([self.step, f"{lr:.6g}", *(f"{m[k]:.6f}" for k in ("loss", "pose", "open", "collision",
                                                                                  "grad_norm")),
                             f"{self.elapsed_s:.1f}"])
            if bar:
                bar.set_postfix(loss=f"{ema:.4f}", pose=f"{m['pose']:.4f}", lr=f"{lr:.2e}", refresh=False)
                bar.update(1)
            last = self.step == a.steps
            if self.val_ds is not None and self.main and (self.step % a.eval_every == 0 or last):
                v = self.validate()
                if vw is None:
                    vw = csv.DictWriter(vfile, fieldnames=["step", *v.keys()])
                    # A run resumed before its first evaluation has an empty val.csv: header it.
                    if vfile.tell() == 0:
                        vw.writeheader()
                vw.writerow({"step": self.step, **v})
                vfile.flush()
                msg = (f"step {self.step}: val trans {v['trans_cm_mean']:.2f} cm (median {v['trans_cm_median']:.2f}, "
                       f"<2 cm {100 * v['trans_within_2cm']:.0f}%), rot {v['rot_deg_mean']:.1f}° "
                       f"(median {v['rot_deg_median']:.1f}), open acc {100 * v['open_acc']:.0f}%, "
                       f"collision acc {100 * v['collision_acc']:.0f}%")
                (bar.write if bar else print)(msg)
            if self.step % a.ckpt_every == 0 or last:
                if self.main:
                    mfile.flush()
                self.save_checkpoint()
                if self.main:
                    plot_curves(self.out / "metrics.csv", self.out / "val.csv", self.out / "loss.png")
            if a.stop_after is not None and self.step - start_step >= a.stop_after:
                stopped = "stop-after"
                break
            if a.time_limit_min is not None and self.agreed((time.monotonic() - t0) / 60.0 >= a.time_limit_min):
                stopped = "time-limit"
                break
        if bar:
            bar.close()
        self.save_checkpoint()
        if self.main:
            mfile.close()
            vfile.close()
            plot_curves(self.out / "metrics.csv", self.out / "val.csv", self.out / "loss.png")
            print(f"stopped ({stopped}) at step {self.step}/{a.steps} after {self.elapsed_s / 60:.1f} min "
                  f"of training", flush=True)
            if a.export and stopped != "stop-after":
                export_safetensors(self.model, a.export, zoom=a.zoom or None)
                print(f"exported {a.export}", flush=True)
        if self.world > 1:
            # Tear down together, the DDP wrapper first: a rank that destroys the group and exits
            # while the other is still writing its checkpoint could abort in gloo's threads
            # ("terminate called without an active exception", about 1 run in 10 on 2 cores).
            torch.distributed.barrier()
            self.net = self.model
            torch.distributed.destroy_process_group()


def zoomed_dataset(ds: KeyframeDataset, zoom: float, jitter_m: float, rng: np.random.Generator) -> KeyframeDataset:
    """``ds`` with every sample replaced by one second-stage view (:func:`.data.jittered_zoom`),
    empty views left out."""
    out = copy.copy(ds)
    out.samples = [z for z in (jittered_zoom(ds, s, zoom, jitter_m, rng) for s in ds.samples) if z is not None]
    if not out.samples:
        raise ValueError(f"{ds.root}: no validation keyframe has a point in its zoomed view")
    return out


def truncate_log(path: Path, last_step: int) -> None:
    """Keeps the header and the rows of ``path`` (a CSV with a ``step`` column) up to ``last_step``."""
    if not path.is_file():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= last_step]
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        csv.writer(f).writerows(keep)
    os.replace(tmp, path)


class TrainLoss(nn.Module):
    """The training loss as a module's forward, so DDP can hook it (PDFactor itself has no
    single forward: encode, denoise and heads are called separately)."""

    def __init__(self, model: PDFactor):
        super().__init__()
        self.model = model

    def forward(self, b, targets, k, weights, generator, ab):
        return batch_loss(self.model, b.cloud, b.lang, b.proprio, targets, k, lang_len=b.lang_len,
                          weights=weights, generator=generator, ab=ab)


def main(argv: Optional[list[str]] = None) -> None:
    args = parse_args(argv)
    Trainer(args).run()


if __name__ == "__main__":
    main()
