#!/usr/bin/env bash
# scripts/train_sim_policy.sh — reproduces models/micro.safetensors (the shipped sim policy) from
# nothing but this repository: record demonstrations in the simulated cell, extract keyframes with
# the node's own code, train the micro preset on the CPU, export for the node.
#
#   scripts/train_sim_policy.sh [WORK_DIR]                # models/micro.safetensors (5 tasks)
#   scripts/train_sim_policy.sh WORK_DIR press_button      # models/press_button.safetensors
#   scripts/train_sim_policy.sh WORK_DIR two_cameras       # the shipped weights fine-tuned for two cameras
#   scripts/train_sim_policy.sh WORK_DIR one_camera_finetune  # its control: the same on the front camera
#   scripts/train_sim_policy.sh WORK_DIR noise_finetune  # the same on the front camera with depth noise
#   scripts/train_sim_policy.sh WORK_DIR extra_wordings  # the same with the extra training paraphrases
#   scripts/train_sim_policy.sh WORK_DIR calib_finetune  # the same with calibration-error augmentation
#   scripts/train_sim_policy.sh WORK_DIR nine_tasks      # the shipped weights fine-tuned on the base and harder tasks
#   scripts/train_sim_policy.sh WORK_DIR nine_tasks_focus  # those weights trained on, the worst-fitted keyframes drawn more
#   scripts/train_sim_policy.sh WORK_DIR nine_tasks_noise  # those trained on, with as many new scenes recorded with depth noise
#   scripts/train_sim_policy.sh WORK_DIR robosuite       # the shipped weights fine-tuned on robosuite's tasks
#   scripts/train_sim_policy.sh WORK_DIR robosuite_noise # the same on clouds recorded with depth noise
#   scripts/train_sim_policy.sh WORK_DIR fine            # PDFactor-2's second stage for the shipped weights
#
# WORK_DIR (default out/train_sim) receives demos_train/ demos_val/ (rosbag2 MCAP, one bag per
# episode), ds_train/ ds_val/ (`pdfactor extract` datasets) and one folder per training run
# (metrics.csv, val.csv, loss.png, checkpoint.pt). The micro recipe is three stages: the first
# 5000 steps of the press_button recipe (WORK_DIR/stage1_press_button/, 30.4 min), stack_blocks'
# two colour words (WORK_DIR/stage_stack_words/, 4.8 min), then all five tasks from those weights
# (WORK_DIR/stage2_all_tasks/, 21.4 min). The weights land in WORK_DIR/micro.safetensors (or
# WORK_DIR/press_button/press_button.safetensors); copy them to models/ to ship them. Only the
# recipe's name is taken: each recipe is fixed so that it reproduces.
# Data: 20 scripted-expert scenes per task (seeds 1000..1019), each scene of the three colour
# tasks recorded once per nameable object (--variants 3), each drawer scene also mirrored; validation 4 episodes per task (seeds
# 2000..2003) and 20 press_button scenes (seeds 3000..3019); for the stack stage each stack_blocks
# training scene once per ordered (top, bottom) pair (--variants 6) and 20 held-out stack scenes
# (seeds 3000..3019). Evaluate with
# `scripts/evaluate.py --seed 1` (episode seeds 100003 + 1009·task + i): disjoint from all of
# them; --seed 0 would reuse training scenes (its seeds are 1009·task + i). Re-running skips
# what exists and resumes a training run from its checkpoint, so a WORK_DIR made by an older
# recipe (no mirrored drawers, a 7000-step stage 1, or press_button bags recorded before the
# button fix, docs/experiments.md) needs a new WORK_DIR; one made by the two-stage recipe goes on
# with the stack stage once its stage 2 is removed
# (WORK_DIR/stage2_all_tasks/ and WORK_DIR/stage2_all_tasks.safetensors).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
WORK="${1:-out/train_sim}"
RECIPE="${2:-micro}"
TASKS=(pick_place_bowl press_button stack_blocks open_drawer pick_any_block)
PY=.venv/bin/python
[[ -x $PY && -x target/release/pdfactor ]] || { echo "run scripts/setup.sh first" >&2; exit 1; }

train_once() {  # train_once RUN_DIR WEIGHTS [train args...]: skipped once WEIGHTS exist, resumed from a checkpoint
    local run=$1 weights=$2; shift 2
    local resume=()
    [[ -f $weights ]] && { echo "$weights exists"; return; }
    [[ -f $run/checkpoint.pt ]] && resume=(--resume)
    $PY -m pdfactor_train.train --out "$run" --export "$weights" "$@" "${resume[@]}"
}

last_bag() {  # last_bag TASK VARIANTS [LAST_SEED]: the name record_demos.py gives the last bag of seeds 1000..1019 (or ..LAST_SEED)
    local last=${3:-1019}
    if (( $2 > 1 )); then echo "${1}_${last}v$(($2 - 1))"; else echo "${1}_${last}"; fi
}
link_bags() {  # link_bags SRC DST: every bag of SRC linked into DST (once)
    local b
    mkdir -p "$2"
    for b in "$1"/*/; do
        b=${b%/}
        [[ -e $2/$(basename "$b") ]] || ln -s "$(cd "$b" && pwd)" "$2/$(basename "$b")"
    done
}

extract_sets() {  # extract_sets DIR PARAMS [EXTRACT_ARGS...]: DIR/demos_{train,val} -> DIR/ds_{train,val} with `pdfactor extract`, each once
    local dir=$1 params=$2 s
    shift 2
    for s in train val; do
        [[ -f $dir/ds_$s/manifest.json ]] || target/release/pdfactor extract --bags "$dir/demos_$s" --params "$params" "$@" --out "$dir/ds_$s"
    done
}

one_task_data() {  # one_task_data DIR TASK VARIANTS: 20 training scenes (seeds 1000..1019) x VARIANTS and 20 held-out scenes (3000..3019), extracted into DIR/ds_train, DIR/ds_val
    local dir=$1 task=$2 variants=$3
    mkdir -p "$dir"
    [[ -d $dir/demos_train/$(last_bag "$task" "$variants") ]] || $PY scripts/record_demos.py --task "$task" --episodes 20 --seed 1000 --variants "$variants" --out "$dir/demos_train" --compress
    [[ -d $dir/demos_val/${task}_3019 ]] || $PY scripts/record_demos.py --task "$task" --episodes 20 --seed 3000 --out "$dir/demos_val" --compress
    extract_sets "$dir" config/sim.yaml
}
press_button_data() {  # the 20 press_button training scenes x 3 buttons and 20 held-out scenes, extracted
    PB="$WORK/press_button"
    one_task_data "$PB" press_button 3
}
# press_button's training command; the micro recipe's stage 1 stops its schedule at step 5000.
PB_TRAIN=(--preset micro --batch 16 --k 32 --lr 6e-4 --warmup 200 --seed 0 --threads 2 --precision bf16
          --time-limit-min 45 --eval-every 1000 --ckpt-every 500)

if [[ $RECIPE == press_button ]]; then
    # One task; each of the 20 training scenes recorded once per button (--variants 3) so that
    # only the colour word tells the targets apart; 20 held-out scenes. bf16 autocast (AMX CPUs:
    # 0.37 instead of 0.49 s/step, pdfactor_train.bench_step); 43.5 min on the 2-core machine. See models/README.md.
    press_button_data
    train_once "$PB/run" "$PB/press_button.safetensors" --data "$PB/ds_train" --val "$PB/ds_val" \
        --steps 7000 "${PB_TRAIN[@]}"
    echo "weights: $PB/press_button.safetensors (copy to models/ to ship)"
    exit 0
fi
FINETUNE_ARGS=()  # more training arguments of finetune_on_cameras (calib_finetune)
variants_of() {  # variants_of TASK: how many times each training scene is recorded (record_demos.py --variants)
    case $1 in
        pick_place_bowl | press_button | stack_blocks) echo 3 ;;  # once per nameable object
        open_drawer) echo 2 ;;                                      # as drawn and mirrored
        stack_three) echo 4 ;;                                      # the roles shifted through the four blocks
        press_two_buttons | block_in_named_bowl) echo 6 ;;          # the named pair or block rotated, the order or bowl swapped
        open_named_drawer) echo 3 ;;                                # once per drawer
        *) echo 1 ;;
    esac
}
record_train() {  # record_train DIR TASK FIRST_SEED [RECORD_ARGS...]: 20 training scenes from FIRST_SEED x variants_of, recorded with REC, once
    local dir=$1 t=$2 first=$3 v
    shift 3
    v=$(variants_of "$t")
    [[ -d $dir/demos_train/$(last_bag "$t" "$v" $((first + 19))) ]] || $PY scripts/record_demos.py --task "$t" --episodes 20 --seed "$first" \
        --variants "$v" "${REC[@]}" "$@" --out "$dir/demos_train" --compress
}
record_tasks() {  # record_tasks DIR TASK...: 20 training scenes per task x variants_of, 4 validation scenes, recorded with REC
    local dir=$1 t
    shift
    for t in "$@"; do
        record_train "$dir" "$t" 1000
        [[ -d $dir/demos_val/${t}_2003 ]] || $PY scripts/record_demos.py --task "$t" --episodes 4 --seed 2000 "${REC[@]}" --out "$dir/demos_val" --compress
    done
}
finetune_on_cameras() {  # finetune_on_cameras NAME CAMERAS [RECORD_ARGS...]: the shipped weights fine-tuned on stage 2's scenes recorded with CAMERAS
    local name=$1 cameras=$2 topics=()
    shift 2
    REC=(--cameras "$cameras" --camera-frame optical "$@")
    # Several cameras publish on /<name>/points: the node's (and extract's) list of them.
    [[ $cameras == *,* ]] && topics=(-p "topics.points:=[/${cameras//,//points,/}/points]")
    record_tasks "$WORK" "${TASKS[@]}"
    extract_sets "$WORK" config/sim.yaml "${topics[@]}"
    train_once "$WORK/$name" "$WORK/$name.safetensors" --data "$WORK/ds_train" --val "$WORK/ds_val" \
        --preset micro --init models/micro.safetensors --steps 2000 --batch 8 --k 32 \
        --lr 3e-4 --warmup 100 --seed 0 --threads 2 --precision "${PRECISION:-fp32}" --balance task \
        --task-weight stack_blocks=2 --task-weight pick_place_bowl=1.5 --task-weight press_button=1.5 \
        --task-weight open_drawer=1.5 --w-translation 4 --aug-shift-z 0 --time-limit-min 40 --eval-every 1000 --ckpt-every 500 \
        "${FINETUNE_ARGS[@]}"
    echo "weights: $WORK/$name.safetensors${topics:+ (node: ${topics[*]})}"
}
if [[ $RECIPE == noise_finetune ]]; then
    # The shipped weights fine-tuned on the front camera with Kinect-like depth noise and
    # dropout in the recorded clouds (record_demos.py --noise, the evaluation's --noise): the
    # one_camera_finetune recipe on noisy data, so that one_camera_finetune is its control.
    finetune_on_cameras noise_finetune front --noise
    exit 0
fi
if [[ $RECIPE == extra_wordings ]]; then
    # The one_camera_finetune recipe on the same scenes, each instruction drawn from the task's
    # training wordings and the extra paraphrases of scripts/sim/extra_wordings.py together
    # (record_demos.py --wordings extra); one_camera_finetune is its control.
    finetune_on_cameras extra_wordings front --wordings extra
    exit 0
fi
if [[ $RECIPE == calib_finetune ]]; then
    # The one_camera_finetune recipe (the same scenes; a WORK_DIR that holds them is reused) with
    # the trainer's calibration-error augmentation: every cloud moved by up to 2 cm and 2 degrees
    # against the TCP and target; one_camera_finetune is its control.
    FINETUNE_ARGS=(--aug-calib-m 0.02 --aug-calib-deg 2)
    finetune_on_cameras calib_finetune front
    exit 0
fi
if [[ $RECIPE == robosuite || $RECIPE == robosuite_noise ]]; then
    # robosuite's UR5e cell (docs/robosuite.md): the shipped weights fine-tuned on robosuite's
    # Lift, Stack and PickPlaceCan scenes (its own placement randomisation), agentview 128x96 in its optical
    # frame, extracted over robosuite's table (config/robosuite.yaml). 20 training scenes per
    # task (seeds 1000..1019), 4 validation scenes (2000..2003); `scripts/evaluate.py --seed 1`
    # draws from neither. robosuite_noise: the same scenes recorded with the evaluation's depth
    # noise and dropout (record_demos.py --noise), in WORK_DIR/robosuite_noise/.
    RS=$WORK NOISE=() NAME=robosuite
    [[ $RECIPE == robosuite_noise ]] && RS=$WORK/robosuite_noise NOISE=(--noise) NAME=robosuite_noise
    for t in robosuite_lift robosuite_stack robosuite_pick_place_can; do
        [[ -d $RS/demos_train/${t}_1019 ]] || $PY scripts/record_demos.py --task "$t" --episodes 20 --seed 1000 --camera-frame optical "${NOISE[@]}" --out "$RS/demos_train" --compress
        [[ -d $RS/demos_val/${t}_2003 ]] || $PY scripts/record_demos.py --task "$t" --episodes 4 --seed 2000 --camera-frame optical "${NOISE[@]}" --out "$RS/demos_val" --compress
    done
    extract_sets "$RS" config/robosuite.yaml
    train_once "$WORK/$NAME" "$WORK/$NAME.safetensors" --data "$RS/ds_train" --val "$RS/ds_val" \
        --preset micro --init models/micro.safetensors --steps 2400 --batch 8 --k 32 \
        --lr 3e-4 --warmup 100 --seed 0 --threads 2 --precision "${PRECISION:-fp32}" --balance task \
        --task-weight robosuite_stack=1.5 --task-weight robosuite_pick_place_can=1.5 --w-translation 4 --aug-shift-z 0 --time-limit-min 45 --eval-every 1000 --ckpt-every 500
    echo "weights: $WORK/$NAME.safetensors (node: --params config/robosuite.yaml -p policy.weights:=...)"
    exit 0
fi
if [[ $RECIPE == fine ]]; then
    # The second stage of PDFactor-2 (node: policy.stages 2, policy.fine_weights): the shipped
    # weights fine-tuned on the five tasks' training scenes (as the micro recipe's last stage
    # records them), every keyframe seen 3x closer about its target plus U(+-4 cm) per axis.
    REC=()
    record_tasks "$WORK" "${TASKS[@]}"
    extract_sets "$WORK" config/sim.yaml
    train_once "$WORK/fine" "$WORK/fine.safetensors" --data "$WORK/ds_train" --val "$WORK/ds_val" \
        --preset micro --init models/micro.safetensors --zoom 3 --zoom-jitter-m 0.04 --steps 3000 --batch 8 --k 32 \
        --lr 3e-4 --warmup 100 --seed 0 --threads 2 --precision "${PRECISION:-fp32}" --balance task \
        --task-weight stack_blocks=2 --task-weight pick_place_bowl=1.5 --task-weight press_button=1.5 \
        --task-weight open_drawer=1.5 --w-translation 4 --aug-shift-z 0 --time-limit-min 45 --eval-every 1000 --ckpt-every 500
    echo "weights: $WORK/fine.safetensors (node: -p policy.stages:=2 -p policy.fine_weights:=...)"
    exit 0
fi
if [[ $RECIPE == nine_tasks || $RECIPE == nine_tasks_focus || $RECIPE == nine_tasks_noise ]]; then
    # The shipped weights fine-tuned on the five base tasks and the four harder ones together
    # (stack_three, press_two_buttons, block_in_named_bowl, open_named_drawer; their scenes hold
    # distractors: a fourth block, a third button, a third block and a second bowl, three
    # drawers), front camera in its optical frame. The base tasks' bags are one_camera_finetune's
    # (WORK_DIR/demos_*, recorded if missing), linked into WORK_DIR/nine_tasks_data/; the harder
    # ones are recorded there, 20 scenes each times their variants, 4 validation scenes.
    N=$WORK/nine_tasks_data
    REC=(--cameras front --camera-frame optical)
    record_tasks "$WORK" "${TASKS[@]}"
    HARDER=(stack_three press_two_buttons block_in_named_bowl open_named_drawer)
    link_bags "$WORK/demos_train" "$N/demos_train"
    link_bags "$WORK/demos_val" "$N/demos_val"
    record_tasks "$N" "${HARDER[@]}"
    extract_sets "$N" config/sim.yaml
    # NINE: the training arguments of all three stages; each adds its own draws.
    NINE=(--preset micro --batch 8 --k 32 --lr 3e-4 --warmup 100 --threads 2 --precision "${PRECISION:-fp32}"
          --balance task --w-translation 4 --aug-shift-z 0 --time-limit-min 40 --ckpt-every 500)
    train_once "$WORK/nine_tasks" "$WORK/nine_tasks.safetensors" --data "$N/ds_train" --val "$N/ds_val" \
        --init models/micro.safetensors --steps 4000 --seed 0 --eval-every 2000 "${NINE[@]}" \
        --task-weight stack_blocks=2 --task-weight stack_three=2 --task-weight pick_place_bowl=1.5 \
        --task-weight press_button=1.5 --task-weight open_drawer=1.5 --task-weight press_two_buttons=1.5 \
        --task-weight block_in_named_bowl=1.5 --task-weight open_named_drawer=1.5
    if [[ $RECIPE == nine_tasks ]]; then echo "weights: $WORK/nine_tasks.safetensors"; exit 0; fi
    # nine_tasks_focus: 5000 more steps from those weights, with the two tasks they never solved
    # drawn more often and, within each task, the keyframes they fitted worst on their own
    # training data (below 80% within 2 cm, pdfactor_train.breakdown) three times as often as the
    # rest. FOCUS: those draws, shared with nine_tasks_noise.
    FOCUS=(--task-weight stack_blocks=2 --task-weight stack_three=4 --task-weight pick_place_bowl=1.5
           --task-weight press_button=1.5 --task-weight open_drawer=1.5 --task-weight press_two_buttons=1.5
           --task-weight block_in_named_bowl=1.5 --task-weight open_named_drawer=3)
    for k in block_in_named_bowl:0 block_in_named_bowl:3 open_drawer:0 open_named_drawer:0 pick_place_bowl:3 \
             press_two_buttons:3 stack_blocks:3 stack_three:0 stack_three:3 stack_three:4 stack_three:6 \
             stack_three:9 stack_three:10; do
        FOCUS+=(--keyframe-weight "$k=3")
    done
    train_once "$WORK/nine_tasks_focus" "$WORK/nine_tasks_focus.safetensors" --data "$N/ds_train" --val "$N/ds_val" \
        --init "$WORK/nine_tasks.safetensors" --steps 5000 --seed 1 --eval-every 2500 "${NINE[@]}" "${FOCUS[@]}"
    if [[ $RECIPE == nine_tasks_focus ]]; then echo "weights: $WORK/nine_tasks_focus.safetensors"; exit 0; fi
    # nine_tasks_noise: 4000 more steps from the focus weights with the same draws, on those
    # scenes and as many new ones (seeds 1100..1119, the same variants) recorded with the
    # evaluation's depth noise and dropout (record_demos.py --noise). The focus weights' gripper
    # head had learnt the clean clouds only: on noisy press_button scenes it opened the gripper
    # for the press in most (docs/experiments.md).
    NZ=$WORK/nine_tasks_noise_data
    link_bags "$N/demos_train" "$NZ/demos_train"
    for t in "${TASKS[@]}" "${HARDER[@]}"; do
        record_train "$NZ" "$t" 1100 --noise
    done
    [[ -f $NZ/ds_train/manifest.json ]] || target/release/pdfactor extract --bags "$NZ/demos_train" --params config/sim.yaml --out "$NZ/ds_train"
    train_once "$WORK/nine_tasks_noise" "$WORK/nine_tasks_noise.safetensors" --data "$NZ/ds_train" --val "$N/ds_val" \
        --init "$WORK/nine_tasks_focus.safetensors" --steps 4000 --seed 2 --eval-every 2000 "${NINE[@]}" "${FOCUS[@]}"
    echo "weights: $WORK/nine_tasks_noise.safetensors"
    exit 0
fi
if [[ $RECIPE == two_cameras || $RECIPE == one_camera_finetune ]]; then
    # The shipped weights fine-tuned for two cameras (front and left, each in its optical frame
    # with the calibration on /tf_static, fused by the node), or, as its control, for the front
    # camera alone with the same recipe: stage 2's scenes and variants recorded with those
    # cameras, extracted as the node reads them, 2000 steps from models/micro.safetensors at half
    # stage 2's learning rate. fp32 by default: bf16 autocast pays only with AMX (on AVX2 it ran
    # 9x slower, pdfactor_train.bench_step).
    if [[ $RECIPE == two_cameras ]]; then finetune_on_cameras two_cameras front,left; else finetune_on_cameras one_camera_finetune front; fi
    exit 0
fi
[[ $RECIPE == micro ]] || { echo "unknown recipe $RECIPE (micro, press_button, two_cameras, one_camera_finetune, noise_finetune, extra_wordings, calib_finetune, nine_tasks, nine_tasks_focus, nine_tasks_noise, robosuite, robosuite_noise or fine)" >&2; exit 2; }

# Stage 1 (30.4 min): the first 5000 steps of the press_button recipe above (its 7000-step
# schedule, stopped where its validation levels off), on the data where the colour word is the
# only thing that tells the targets apart: here the network learns to find the named object.
press_button_data
train_once "$WORK/stage1_press_button" "$WORK/stage1_press_button.safetensors" --data "$PB/ds_train" --val "$PB/ds_val" \
    --steps 5000 --schedule-steps 7000 "${PB_TRAIN[@]}"
# The stack stage (4.8 min): from the stage-1 weights, only the two stack_blocks
# keyframes that must find a named block (--keyframes 0,3: the first observation -> the block to
# pick, the lift -> the block to put it on), on each scene recorded once per ordered pair (red on
# blue and blue on red share a layout, so only the word order tells them apart). Stage 1 reads
# one colour word; this teaches the second, which stage 2 alone often misread (the previous
# weights carried the block to the third one in 10 of 19 failures after a right first grasp,
# docs/experiments.md).
SW="$WORK/stack_pairs"
one_task_data "$SW" stack_blocks 6
train_once "$WORK/stage_stack_words" "$WORK/stage_stack_words.safetensors" --data "$SW/ds_train" --val "$SW/ds_val" \
    --keyframes 0,3 --preset micro --init "$WORK/stage1_press_button.safetensors" --steps 1400 --batch 8 --k 32 \
    --lr 6e-4 --warmup 200 --seed 0 --threads 2 --precision bf16 --w-translation 4 --aug-shift-z 0 \
    --time-limit-min 6.5 --eval-every 700 --ckpt-every 500
# Data for stage 2: each training scene of the three colour tasks recorded once per object an
# instruction can name (--variants 3: same layout, only the named object changes), 20 scenes per
# task (seeds 1000..1019; press_button's and stack_blocks' are linked, below); open_drawer and
# pick_any_block 20 episodes each, open_drawer's each recorded with its mirror too (--variants 2:
# the cabinet on the other side of the table, 20 per side); validation 4 episodes per task
# (seeds 2000..2003).
# press_button's bags are stage 1's and stack_blocks' are the stack stage's variants 0-2 (byte for
# byte what --variants 3 records): linked, not recorded again. A bag directory recorded here by
# an earlier run stays.
mkdir -p "$WORK/demos_train"
for b in "$WORK"/press_button/demos_train/press_button_* "$SW"/demos_train/stack_blocks_*; do
    name=$(basename "$b")
    [[ $name == stack_blocks_*v[345] ]] && continue
    link="$WORK/demos_train/$name"
    [[ -d $link && ! -L $link ]] || ln -sfn "$(cd "$b" && pwd)" "$link"
done
REC=()
record_tasks "$WORK" "${TASKS[@]}"
extract_sets "$WORK" config/sim.yaml
# Stage 2 (21.4 min, so 56.6 min in all): all five tasks from the stack stage's weights, drawn by task
# (--balance task) with stack_blocks twice and pick_place_bowl / press_button / open_drawer 1.5x
# the share of pick_any_block; batch 8 (1.7x the updates per second of batch 16 here); each
# translation number weighted 4x a rotation number in the pose loss (--w-translation 4); no
# vertical shift augmentation (--aug-shift-z 0: with ±4 cm, pick_place_bowl lifted to 0.20 m
# instead of 0.15 and missed the bowl, docs/experiments.md).
train_once "$WORK/stage2_all_tasks" "$WORK/stage2_all_tasks.safetensors" --data "$WORK/ds_train" --val "$WORK/ds_val" \
    --preset micro --init "$WORK/stage_stack_words.safetensors" --steps 6000 --batch 8 --k 32 \
    --lr 6e-4 --warmup 200 --seed 0 --threads 2 --precision bf16 --balance task \
    --task-weight stack_blocks=2 --task-weight pick_place_bowl=1.5 --task-weight press_button=1.5 \
    --task-weight open_drawer=1.5 --w-translation 4 --aug-shift-z 0 --time-limit-min 26.2 --eval-every 3000 --ckpt-every 500
cp "$WORK/stage2_all_tasks.safetensors" "$WORK/micro.safetensors"
echo "weights: $WORK/micro.safetensors (copy to models/ to ship)"
