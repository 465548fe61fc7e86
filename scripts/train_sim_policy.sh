#!/usr/bin/env bash
# scripts/train_sim_policy.sh — reproduces models/micro.safetensors (the shipped sim policy) from
# nothing but this repository: record demonstrations in the simulated cell, extract keyframes with
# the node's own code, train the micro preset on the CPU, export for the node.
#
#   scripts/train_sim_policy.sh [WORK_DIR]                # models/micro.safetensors (5 tasks)
#   scripts/train_sim_policy.sh WORK_DIR press_button      # models/press_button.safetensors
#
# WORK_DIR (default out/train_sim) receives demos_train/ demos_val/ (rosbag2 MCAP, one bag per
# episode), ds_train/ ds_val/ (`pdfactor extract` datasets) and micro_k32/ (metrics.csv, val.csv,
# loss.png, checkpoint.pt). The weights land in WORK_DIR/micro.safetensors; copy them to models/
# to ship them. Only the recipe's name is taken: each recipe is fixed so that it reproduces.
# Data recipe: 20 scripted-expert episodes per task for the five tasks (seeds 1000..1019), 4
# held-out episodes per task for validation (seeds 2000..2003). Evaluate with
# `scripts/evaluate.py --seed 1` (episode seeds 100003 + 1009·task + i): disjoint from both;
# --seed 0 would reuse training scenes (its seeds are 1009·task + i). Re-running resumes the training run
# from its checkpoint.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
WORK="${1:-out/train_sim}"
RECIPE="${2:-micro}"
TASKS=(pick_place_bowl press_button stack_blocks open_drawer pick_any_block)
PY=.venv/bin/python
[[ -x $PY && -x target/release/pdfactor ]] || { echo "run scripts/setup.sh first" >&2; exit 1; }

if [[ $RECIPE == press_button ]]; then
    # One task; each of the 20 training scenes recorded once per button (--variants 3) so that
    # only the colour word tells the targets apart; 20 held-out scenes. bf16 autocast (AMX CPUs:
    # 0.37 instead of 0.49 s/step, pdfactor_train.bench_step); 43.5 min on the 2-core machine. See models/README.md.
    PB="$WORK/press_button"
    mkdir -p "$PB"
    [[ -d $PB/demos_train/press_button_1019v2 ]] || $PY scripts/record_demos.py --task press_button --episodes 20 --seed 1000 --variants 3 --out "$PB/demos_train" --compress
    [[ -d $PB/demos_val/press_button_3019 ]] || $PY scripts/record_demos.py --task press_button --episodes 20 --seed 3000 --out "$PB/demos_val" --compress
    for s in train val; do
        [[ -f $PB/ds_$s/manifest.json ]] || target/release/pdfactor extract --bags "$PB/demos_$s" --params config/sim.yaml --out "$PB/ds_$s"
    done
    resume=()
    [[ -f $PB/run/checkpoint.pt ]] && resume=(--resume)
    [[ -f $PB/press_button.safetensors ]] || PYTHONPATH=scripts $PY -m pdfactor_train.train --data "$PB/ds_train" --val "$PB/ds_val" \
        --out "$PB/run" --preset micro --steps 7000 --batch 16 --k 32 --lr 6e-4 --warmup 200 --seed 0 --threads 2 \
        --precision bf16 --time-limit-min 45 --eval-every 1000 --ckpt-every 500 --export "$PB/press_button.safetensors" "${resume[@]}"
    echo "weights: $PB/press_button.safetensors (copy to models/ to ship)"
    exit 0
fi
[[ $RECIPE == micro ]] || { echo "unknown recipe $RECIPE (micro or press_button)" >&2; exit 2; }

mkdir -p "$WORK"
for t in "${TASKS[@]}"; do
    [[ -d $WORK/demos_train/${t}_1019 ]] || $PY scripts/record_demos.py --task "$t" --episodes 20 --seed 1000 --out "$WORK/demos_train" --compress
    [[ -d $WORK/demos_val/${t}_2003 ]] || $PY scripts/record_demos.py --task "$t" --episodes 4 --seed 2000 --out "$WORK/demos_val" --compress
done
for s in train val; do
    [[ -f $WORK/ds_$s/manifest.json ]] || target/release/pdfactor extract --bags "$WORK/demos_$s" --params config/sim.yaml --out "$WORK/ds_$s"
done
# One run: 6000 steps, K = 32 noise levels per keyframe (the denoiser is ~5% of a step, so 32
# instead of 8 costs ~5% and gives the encoder 4× the supervision per pass), both cores
# (0.55–0.6 s/step on a quiet 2-core machine: ~57 min). --time-limit-min keeps it inside the
# hour if the machine is slower; re-running resumes from the checkpoint.
stage() {  # stage NAME [args...]
    local name=$1; shift
    local resume=()
    [[ -f $WORK/$name/checkpoint.pt && ! -f $WORK/$name.safetensors ]] && resume=(--resume)
    [[ -f $WORK/$name.safetensors ]] && { echo "$WORK/$name.safetensors exists"; return; }
    PYTHONPATH=scripts $PY -m pdfactor_train.train --data "$WORK/ds_train" --val "$WORK/ds_val" --out "$WORK/$name" \
        --preset micro --batch 16 --ckpt-every 200 --export "$WORK/$name.safetensors" \
        "${resume[@]}" "$@"
}
stage micro_k32 --steps 6000 --k 32 --threads 2 --lr 6e-4 --warmup 200 --seed 0 --eval-every 1000 --time-limit-min 58
cp "$WORK/micro_k32.safetensors" "$WORK/micro.safetensors"
echo "weights: $WORK/micro.safetensors (copy to models/ to ship)"
