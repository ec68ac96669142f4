#!/usr/bin/env bash
# make reproduce: the shipped demo checkpoint from nothing, by the project's own pipeline:
#   collect (scripted expert through the graph) -> annotate (first frame, simulator masks as scribbles)
#   -> bag2dataset (tabletop VOS) -> train (config/train_cpu.yaml's model unless MODEL=) -> checkpoints/<task>/ + provenance.json
# TASK, N, SEED, EPOCHS, MODEL, TRAIN_SET, ACTION_NOISE, IMAGES and WORK override the defaults; stages whose output exists are skipped (resumable).
# SEEDS="0 1 2": the paper's protocol, one model per training seed from the same demonstrations (collected with SEED):
#   runs in $WORK/run-seed<k>, shipped to $OUT/seed<k>/; groot_eval --seeds 0 1 2 --checkpoint <one per seed>.
set -euo pipefail
cd "$(dirname "$0")/.."
TASK=${TASK:-stack}
N=${N:-50}
SEED=${SEED:-0}
SEEDS=${SEEDS:-}       # empty: one model, trained with SEED, in $WORK/run, shipped to $OUT
MODEL=${MODEL:-}         # a configuration in groot_policy.factory.CONFIGS; empty: config/train_cpu.yaml's
MODEL_SET=(); [ -n "$MODEL" ] && MODEL_SET=(--set model="$MODEL")
# Per-task training defaults (the shipped checkpoints' recipes, docs/training.md). EPOCHS: lift 200, stack 150.
# TRAIN_SET: config keys set on top of config/train_cpu.yaml (groot_train --set), space-separated KEY=VALUE;
# stack's adds the object-instance augmentation, which its new-object setting needs.
case "$TASK" in
  stack) EPOCHS=${EPOCHS:-150}; TRAIN_SET=${TRAIN_SET-"object_scale=[0.8,1.5]"} ;;
  libero_*) EPOCHS=${EPOCHS:-150}; TRAIN_SET=${TRAIN_SET-} ;;
  *) EPOCHS=${EPOCHS:-200}; TRAIN_SET=${TRAIN_SET-} ;;
esac
read -r -a TRAIN_KEYS <<< "$TRAIN_SET"   # split on spaces, no globbing of "[...]"
EXTRA_SET=(); for kv in "${TRAIN_KEYS[@]}"; do EXTRA_SET+=(--set "$kv"); done
IMAGES=${IMAGES:-84}   # also keep 84x84 RGB-D frames in the training set, for the end-to-end baseline
# DART-style actuation noise while collecting (sim_bridge action_noise): the expert's recorded commands stay clean
# while the executed motion is perturbed, so the demonstrations show recoveries (docs/simulation.md).
ACTION_NOISE=${ACTION_NOISE:-0.0}
WORK=${WORK:-work/reproduce/$TASK}
OUT=${OUT:-checkpoints/$TASK}
BIN=.venv/bin
case "$TASK" in
  lift) NAMES="cube,robot" ;;
  stack) NAMES="red cube,green cube,robot" ;;
  pick_place_can) NAMES="can,robot" ;;
  libero_moka_pot) NAMES="moka pot,stove,robot" ;;
  libero_frying_pan) NAMES="frying pan,stove,robot" ;;
  libero_mug_on_plate) NAMES="yellow and white mug,right plate,robot" ;;
  *) echo "reproduce: TASK=$TASK: expected lift, stack, pick_place_can, libero_moka_pot, libero_frying_pan or libero_mug_on_plate" >&2; exit 2 ;;
esac
mkdir -p "$WORK" "$OUT"
started=$(date +%s)
stage() { echo; echo "=== reproduce [$TASK]: $* ($(( $(date +%s) - started )) s)"; }

if [ ! -f "$WORK/bags/.complete" ]; then
  stage "collect $N demonstrations (seed $SEED, action noise $ACTION_NOISE)"
  rm -rf "$WORK/bags"
  $BIN/groot_launch config/graphs/collect.yaml -p sim_bridge.task="$TASK" -p expert_teleop.task="$TASK" \
    -p sim_bridge.episodes="$N" -p sim_bridge.seed="$SEED" -p sim_bridge.action_noise="$ACTION_NOISE" \
    -p recorder.output_dir="$WORK/bags"
  touch "$WORK/bags/.complete"
fi
FIRST_BAG=$(ls -d "$WORK"/bags/*/ | head -1)
if [ ! -f "$WORK/annotation/annotation.yaml" ]; then
  stage "annotate the first frame of ${FIRST_BAG}"
  $BIN/groot_annotate "$FIRST_BAG" --scribbles-from-sim-masks --names "$NAMES" --out "$WORK/annotation"
fi
if [ ! -f "$WORK/dataset.hdf5" ]; then
  stage "bags -> training set"
  $BIN/groot_bag2dataset "$WORK"/bags/*/ --annotation "$WORK/annotation" --out "$WORK/dataset.hdf5" --images "$IMAGES"
fi
train_and_ship() {   # training seed, run folder, shipped folder
  local seed=$1 run=$2 out=$3
  stage "train seed $seed ($EPOCHS epochs, model ${MODEL:-of config/train_cpu.yaml}; resumes from $run/last.pt)"
  local resume=""; [ -f "$run/last.pt" ] && resume="--resume"
  $BIN/groot_train --config config/train_cpu.yaml --dataset "$WORK/dataset.hdf5" --out "$run" \
    --set epochs="$EPOCHS" --set seed="$seed" "${MODEL_SET[@]}" "${EXTRA_SET[@]}" $resume
  # The final epoch's checkpoint (the end of a cosine cycle), not the lowest-loss one: the lowest training loss was
  # not the most robust closed-loop policy in the project's early closed-loop runs.
  local checkpoint; checkpoint=$(printf "epoch_%03d.pt" "$EPOCHS")
  [ -f "$run/$checkpoint" ] || checkpoint=best.pt
  stage "ship $out ($checkpoint)"
  $BIN/python -m groot_policy.provenance --run "$run" --checkpoint "$checkpoint" --dataset "$WORK/dataset.hdf5" \
    --annotation "$WORK/annotation" --out "$out" --command "make reproduce TASK=$TASK N=$N SEED=$SEED${SEEDS:+ SEEDS=\"$SEEDS\"} EPOCHS=$EPOCHS${MODEL:+ MODEL=$MODEL}${TRAIN_SET:+ TRAIN_SET=\"$TRAIN_SET\"} ACTION_NOISE=$ACTION_NOISE" \
    --seconds "$(( $(date +%s) - started ))"
}
if [ -z "$SEEDS" ]; then
  train_and_ship "$SEED" "$WORK/run" "$OUT"
else
  CHECKPOINTS=()
  for k in $SEEDS; do
    train_and_ship "$k" "$WORK/run-seed$k" "$OUT/seed$k"
    CHECKPOINTS+=("$OUT/seed$k/policy.pt")
  done
  echo "evaluate the protocol (a trained model per seed): $BIN/groot_eval --task $TASK --seeds $SEEDS" \
    "--checkpoint ${CHECKPOINTS[*]} --annotation $OUT/seed${SEEDS%% *}/annotation --episodes 20 --out results/eval/$TASK"
fi
stage "done"
