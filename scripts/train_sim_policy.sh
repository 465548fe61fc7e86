#!/usr/bin/env bash
# scripts/train_sim_policy.sh — reproduces models/micro.safetensors (the shipped sim policy) from
# nothing but this repository: record demonstrations in the simulated cell, extract keyframes with
# the node's own code, train the micro preset on the CPU, export for the node.
#
#   scripts/train_sim_policy.sh [WORK_DIR] [-- extra pdfactor_train.train args]
#
# WORK_DIR (default out/train_sim) receives demos_train/ demos_val/ (rosbag2 MCAP, one bag per
# episode), ds_train/ ds_val/ (`pdfactor extract` datasets) and run/ (metrics.csv, val.csv,
# loss.png, checkpoint.pt). The weights land in WORK_DIR/micro.safetensors; copy them to models/
# to ship them. Data recipe: 20 scripted-expert episodes per task for the five tasks (seeds
# 1000..1019), 4 held-out episodes per task for validation (seeds 2000..2003); evaluation seeds
# (scripts/evaluate.py --seed 0) are disjoint from both. Re-running resumes the training run if
# WORK_DIR/run/checkpoint.pt exists.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
WORK="${1:-out/train_sim}"
[[ $# -gt 0 ]] && shift
[[ "${1:-}" == "--" ]] && shift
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
RESUME=()
[[ -f $WORK/run/checkpoint.pt ]] && RESUME=(--resume)
PYTHONPATH=scripts $PY -m pdfactor_train.train --data "$WORK/ds_train" --val "$WORK/ds_val" --out "$WORK/run" \
    --preset micro --steps 2400 --batch 16 --k 8 --lr 6e-4 --warmup 200 --seed 0 --threads 1 \
    --eval-every 300 --ckpt-every 100 --time-limit-min 57 --export "$WORK/micro.safetensors" "${RESUME[@]}" "$@"
