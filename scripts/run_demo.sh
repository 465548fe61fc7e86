#!/usr/bin/env bash
# scripts/run_demo.sh — the main job: the pdfactor node drives the simulated workcell end to end.
#   1. scripts/setup.sh (idempotent).
#   2. scripts/evaluate.py --policy node: the MuJoCo UR5e + 2F-85 cell (camera, robot) runs in
#      one process and talks to `target/release/pdfactor node --params config/sim.yaml` (the
#      shipped policy models/micro.safetensors) and `target/release/pdfactor bridge --params
#      config/sim_bridge.yaml` only over ROS 2 topics, as on a real cell: the camera's cloud in
#      its optical frame on /points with the calibration on /tf_static, /joint_states,
#      /instruction in; the node's /pdfactor/action planned by the bridge and executed through
#      the UR driver's trajectory topic and the gripper command; the node waits for the bridge's
#      result of each action. EPISODES seeded episodes of every task, then the success table
#      (out/demo/eval.json; logs out/demo/eval/pdfactor_node.log, pdfactor_bridge.log), and the
#      first episode of each task as an animated GIF with the chosen targets and the sampled
#      candidates drawn in (out/demo/videos/<task>_<seed>.gif).
#   With --expert the scripted expert replaces the node (a check of the cell and the ROS path).
# Usage: scripts/run_demo.sh [--episodes N] [--tasks "a b"] [--params FILE] [--expert] [--no-setup]
#   --episodes N  episodes per task (default 3)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

EPISODES=3
TASKS="pick_place_bowl press_button stack_blocks open_drawer pick_any_block"
PARAMS=config/sim.yaml
POLICY=node
SETUP=1
while [[ $# -gt 0 ]]; do
    case "$1" in
        --episodes) EPISODES="$2"; shift 2 ;;
        --tasks) TASKS="$2"; shift 2 ;;
        --params) PARAMS="$2"; shift 2 ;;
        --expert) POLICY=expert; shift ;;
        --no-setup) SETUP=0; shift ;;
        -h|--help) sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "run_demo.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done

[[ $SETUP == 1 ]] && scripts/setup.sh
# shellcheck source=scripts/env.sh
source scripts/env.sh
[[ -x target/release/pdfactor ]] || { echo "target/release/pdfactor missing: run scripts/setup.sh" >&2; exit 1; }

ROS_DOMAIN_ID="$(.venv/bin/python scripts/ros_harness.py free-domain)"
export ROS_DOMAIN_ID
mkdir -p out/demo
echo "demo: simulated workcell, policy: $POLICY ($PARAMS), $EPISODES episode(s) per task, ROS_DOMAIN_ID=$ROS_DOMAIN_ID"
# shellcheck disable=SC2086
exec .venv/bin/python scripts/evaluate.py --policy "$POLICY" --params "$PARAMS" --episodes "$EPISODES" --seed 1 \
    --camera-frame optical --tasks $TASKS --json out/demo/eval.json --log-dir out/demo/eval \
    --video out/demo/videos --video-episodes 1
