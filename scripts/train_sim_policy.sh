#!/usr/bin/env bash
# scripts/train_sim_policy.sh — reproduces models/micro.safetensors (the shipped sim policy) from
# nothing but this repository: record demonstrations in the simulated cell, extract keyframes with
# the node's own code, train the micro preset on the CPU, export for the node.
#
#   scripts/train_sim_policy.sh [WORK_DIR]
#
# WORK_DIR (default out/train_sim) receives demos_train/ demos_val/ (rosbag2 MCAP, one bag per
# episode), ds_train/ ds_val/ (`pdfactor extract` datasets) and stage1/ stage2/ (metrics.csv, val.csv,
# loss.png, checkpoint.pt). The weights land in WORK_DIR/micro.safetensors; copy them to models/
# to ship them. Extra arguments are not taken: the recipe is fixed so that it reproduces.
# Data recipe: 20 scripted-expert episodes per task for the five tasks (seeds 1000..1019), 4
# held-out episodes per task for validation (seeds 2000..2003). Evaluate with
# `scripts/evaluate.py --seed 1` (episode seeds 100003 + 1009·task + i): disjoint from both;
# --seed 0 would reuse training scenes (its seeds are 1009·task + i). Re-running resumes the training run if
# a stage's checkpoint exists.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
WORK="${1:-out/train_sim}"
TASKS=(pick_place_bowl press_button stack_blocks open_drawer pick_any_block)
PY=.venv/bin/python
[[ -x $PY && -x target/release/pdfactor ]] || { echo "run scripts/setup.sh first" >&2; exit 1; }

mkdir -p "$WORK"
for t in "${TASKS[@]}"; do
    [[ -d $WORK/demos_train/${t}_1019 ]] || $PY scripts/record_demos.py --task "$t" --episodes 20 --seed 1000 --out "$WORK/demos_train" --compress
    [[ -d $WORK/demos_val/${t}_2003 ]] || $PY scripts/record_demos.py --task "$t" --episodes 4 --seed 2000 --out "$WORK/demos_val" --compress
done
for s in train val; do
    [[ -f $WORK/ds_$s/manifest.json ]] || target/release/pdfactor extract --bags "$WORK/demos_$s" --params config/sim.yaml --out "$WORK/ds_$s"
done
# Stage 1: 2400 steps from the seeded initialisation (39 min here, 1 thread).
# Stage 2: 1200 more steps from stage 1's weights with a fresh, lower cosine schedule (19 min).
# Together 58 min of training on the 2-core development machine. Each stage resumes from its own
# checkpoint when re-run.
stage() {  # stage NAME [args...]
    local name=$1; shift
    local resume=()
    [[ -f $WORK/$name/checkpoint.pt && ! -f $WORK/$name.safetensors ]] && resume=(--resume)
    [[ -f $WORK/$name.safetensors ]] && { echo "$WORK/$name.safetensors exists"; return; }
    PYTHONPATH=scripts $PY -m pdfactor_train.train --data "$WORK/ds_train" --val "$WORK/ds_val" --out "$WORK/$name" \
        --preset micro --batch 16 --k 8 --threads 1 --ckpt-every 100 --export "$WORK/$name.safetensors" \
        "${resume[@]}" "$@"
}
stage stage1 --steps 2400 --lr 6e-4 --warmup 200 --seed 0 --eval-every 300 --time-limit-min 57
stage stage2 --init "$WORK/stage1.safetensors" --steps 1200 --lr 3e-4 --warmup 50 --seed 1 --eval-every 300 --time-limit-min 20
cp "$WORK/stage2.safetensors" "$WORK/micro.safetensors"
echo "weights: $WORK/micro.safetensors (copy to models/ to ship)"
