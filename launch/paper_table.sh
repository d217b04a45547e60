#!/usr/bin/env bash
# The paper's simulation tables: for push_buttons, sort_blocks and wipe_dish, collect 150 demonstrations,
# train SAGE and the Diffusion Policy baseline (model.use_state=False) with configs/sim_cpu.py, evaluate 20
# trials on the standard and the distracting variant, run the endless sort_blocks protocol (3 trials), and
# write RESULTS.md. SAGE is evaluated with its trained guidance scale and again with guidance off (w = 0). It
# takes hours on a CPU, so every step is skipped when its result exists: rerun the same command to continue
# where it stopped. It prints where it stands before each step.
#   bash launch/paper_table.sh [OUT]        (default results/paper; CONFIG=configs/sim_gpu.py on a GPU)
#   METHODS=sage bash launch/paper_table.sh (SAGE on every task first; the baseline in a later sitting)
#   ENSEMBLE_SEEDS=sort_blocks=1,2 bash launch/paper_table.sh (also a 3-seed ensemble of SAGE on sort_blocks)
# The demonstrations are made the way RESULTS.md's readings found best for SAGE: DART-style disturbances
# (PERTURB=0.03), near misses that are retried (NEAR_MISS=0.1), and push_buttons recorded on its clutter
# variant (extra buttons in colours the distracting variant does not use), and sort_blocks recorded on its
# clutter variant (the endless variant plus blocks in colours neither the task nor its distracting variant
# uses) cut after 6 placements (PLACEMENTS=6), so its demonstrations show the stage wrapping from blue_2 to
# red_1 that the endless protocol needs, with wrong-colour detours on 8 approaches in 10 (DETOUR=0.8).
# PERTURB=0 NEAR_MISS=0 DETOUR=0 TRAIN_VARIANTS= gives the clean demonstrations of the earlier tables.
# Collect into a new OUT after the tasks or experts change: a dataset directory is appended to, not replaced.
set -euo pipefail
cd "$(dirname "$0")/.."
bash launch/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
PY=.venv/bin/python
OUT=${1:-results/paper}
CONFIG=${CONFIG:-configs/sim_cpu.py}
IMAGE_SIZE=${IMAGE_SIZE:-64}
EPISODES=${EPISODES:-150}
TRIALS=${TRIALS:-20}
TASKS=${TASKS:-"push_buttons sort_blocks wipe_dish"}
# DART-style disturbances of the expert's executed TCP targets, in metres (sage_jax.collect --perturb; 0 = none)
PERTURB=${PERTURB-0.03}
# probability per press, grasp or dip that the expert misses and retries (sage_jax.collect --near_miss; 0 = none;
# 0.2 on sort_blocks doubled the policy's own missed closes, at the near misses' distance: RESULTS.md, 2026-12-24)
NEAR_MISS=${NEAR_MISS-0.1}
# probability per sort_blocks approach that the arm first hovers over a block of the other colour, the recorded
# actions going to the right one (sage_jax.collect --detour; 0 = none; only sort_blocks has detours)
DETOUR=${DETOUR-0.8}
# probability per sort_blocks approach that the arm (also) hovers over an empty rack slot, the recorded actions
# going to the right block (sage_jax.collect --empty_detour; 0 = none; only sort_blocks)
EMPTY_DETOUR=${EMPTY_DETOUR-0}
# probability per sort_blocks grasp that the descent first stops beside the block, above its top, then over it,
# the recorded actions going straight down (sage_jax.collect --aim_detour; 0 = none; only sort_blocks; 0.5 left the
# policy's missed closes as many and as far off, and made more grasps of unseen colours: RESULTS.md, 2026-12-24)
AIM_DETOUR=${AIM_DETOUR-0}
# probability per sort_blocks grasp (where no aim detour was drawn) that the descent first stops at grasp height
# beside the block and slides over it, gripper open, the recorded actions going straight down
# (sage_jax.collect --low_aim_detour; 0 = none; only sort_blocks; 0.3 beside the near misses left the missed
# closes as many and as far off and the endless trials timing out more: RESULTS.md, 2026-12-25)
LOW_AIM_DETOUR=${LOW_AIM_DETOUR-0}
# probability per sort_blocks grasp that the descent stops over the block, 55-70 mm above the table, for 4-8
# steps before it goes down, executed and recorded alike (sage_jax.collect --pregrasp_pause; 0 = none; 0.8 made
# distracting 54/60, 36/60 and 49/60 with three training seeds, endless about 290 of 450 with the two fully run
# against the tables' 402; 0.4 made 44/60: RESULTS.md, 2026-12-25)
PREGRASP_PAUSE=${PREGRASP_PAUSE-0}
# task:variant names to collect the demonstrations from instead of the standard task (evaluation stays on
# the standard and distracting variants), e.g. TRAIN_VARIANTS=push_buttons:clutter
TRAIN_VARIANTS=${TRAIN_VARIANTS-push_buttons:clutter sort_blocks:clutter}
# placements after which a demonstration of sort_blocks:endless ends (sage_jax.collect --placements; used when
# TRAIN_VARIANTS names one of the endless variants: sort_blocks:endless, or :clutter / :clutter_near /
# :clutter_orange, the endless variant with blocks of other colours in the rack): past 4, the stage wraps from
# blue_2 to red_1 once
PLACEMENTS=${PLACEMENTS-6}
# training steps per task where they differ from the config's, as task=steps (both methods alike; empty:
# the config's 6000 for every task). sort_blocks and wipe_dish train for 9000. On sort_blocks (whose
# 6-placement demonstrations hold 84-92k frames, 3-4x the others') SAGE made 0.90 at the last stage against
# 0.75 at 6000, and on wipe_dish 0.95 against 0.85 (RESULTS.md, 2026-12-20). A 9000-step SAGE run takes 36-49
# minutes on 2 cores, depending on the machine's speed that day. A run marked TRAINED is skipped whatever
# its steps: the training-time table of RESULTS.md shows each run's steps.
TRAIN_STEPS=${TRAIN_STEPS-sort_blocks=9000 wipe_dish=9000}
# extra sage_jax.train flags for every run, e.g. TRAIN_FLAGS=--config.train.skip_missed_actions=True
TRAIN_FLAGS=${TRAIN_FLAGS-}
# which models to train and evaluate on each task (sage: SAGE; dp: the Diffusion Policy baseline)
METHODS=${METHODS:-"sage dp"}
# SAGE trained again with other seeds, per task as task=seed,seed (empty: none; runs ${task}_sage_seedN):
# SAGE's run and these act as one seed ensemble (sage_jax/policy_ensemble.py: sage_jax.evaluate with the runs
# comma-separated, --ensemble_combine ENSEMBLE_COMBINE, medoid: each member denoises its own chunk and the
# one nearest the others is taken), evaluated with the trained guidance scale and with w = 0 as the "seed
# ensemble" rows
ENSEMBLE_SEEDS=${ENSEMBLE_SEEDS-}
ENSEMBLE_COMBINE=${ENSEMBLE_COMBINE:-medoid}
# the file the tables are written to. An experiment into its own OUT can write them beside its results
# (RESULTS=$OUT/RESULTS.md) and leave the project's RESULTS.md as it is; the tables and readings it has no
# results for are taken from that file if it exists, else from RESULTS.md.
RESULTS=${RESULTS:-RESULTS.md}
mkdir -p "$OUT"
say() { echo "[paper_table $(date +%H:%M:%S)] $*"; }
# evaluate LABEL DEST ARGS...: sage_jax.evaluate ARGS --out DEST, unless DEST already holds results
evaluate() {
  local label=$1 dest=$2; shift 2
  if [ -f "$dest/results.json" ]; then say "$label: evaluated (skip)"; return; fi
  say "$label -> $dest"
  $PY -m sage_jax.evaluate "$@" --out "$dest"
}
# train LABEL RUN FLAGS...: sage_jax.train into RUN, unless RUN is marked trained
train() {
  local label=$1 run=$2; shift 2
  if [ -f "$run/offline_eval.json" ] || [ -f "$run/TRAINED" ]; then
    say "$label: trained (skip)"
    return
  fi
  say "$label: training -> $run (resumes from its last checkpoint)"
  local start
  start=$(date +%s)
  $PY -m sage_jax.train --config "$CONFIG" --workdir "$run" --config.dataset="$data" "$@"
  echo "$(( $(date +%s) - start ))" > "$run/TRAIN_SECONDS_LAST_SITTING"
  touch "$run/TRAINED"
}
# evaluate_method TAG LABEL CHECKPOINT FLAGS...: standard and distracting (and endless on sort_blocks)
evaluate_method() {
  local ev=$1 label=$2 checkpoint=$3; shift 3
  for variant in standard distracting; do
    name=$([ "$variant" = standard ] && echo "$task" || echo "$task:distracting")
    evaluate "$name/$label: $TRIALS trials" "$OUT/eval/${task}_${ev}_${variant}" \
      --checkpoint "$checkpoint" --task "$name" --trials "$TRIALS" "$@"
  done
  if [ "$task" = sort_blocks ]; then
    evaluate "endless/$label: 3 trials" "$OUT/eval/sort_blocks_${ev}_endless" \
      --checkpoint "$checkpoint" --task sort_blocks --endless --trials 3 "$@"
  fi
}

for task in $TASKS; do
  data="$OUT/data/$task"
  source_task=$task
  for tv in $TRAIN_VARIANTS; do [ "${tv%%:*}" = "$task" ] && source_task=$tv; done
  detour=$([ "$task" = sort_blocks ] && echo "$DETOUR" || echo 0)
  empty_detour=$([ "$task" = sort_blocks ] && echo "$EMPTY_DETOUR" || echo 0)
  aim_detour=$([ "$task" = sort_blocks ] && echo "$AIM_DETOUR" || echo 0)
  low_aim_detour=$([ "$task" = sort_blocks ] && echo "$LOW_AIM_DETOUR" || echo 0)
  pregrasp_pause=$([ "$task" = sort_blocks ] && echo "$PREGRASP_PAUSE" || echo 0)
  # the endless variants (sage_jax.sim.registry.ENDLESS_VARIANTS) take PLACEMENTS, the others 0
  placements=$($PY -c "import sys; from sage_jax.sim.registry import is_endless, parse_task
print($PLACEMENTS if is_endless(*parse_task(sys.argv[1])) else 0)" "$source_task") || exit 1
  say "$task: dataset ($EPISODES episodes of $source_task) -> $data"
  $PY -m sage_jax.collect --task "$source_task" --episodes "$EPISODES" --image_size "$IMAGE_SIZE" \
    --perturb "$PERTURB" --near_miss "$NEAR_MISS" --detour "$detour" --empty_detour "$empty_detour" \
    --aim_detour "$aim_detour" --low_aim_detour "$low_aim_detour" \
    --pregrasp_pause "$pregrasp_pause" --placements "$placements" --out "$data"
  for method in $METHODS; do
    run="$OUT/runs/${task}_$method"
    flag=$([ "$method" = dp ] && echo "--config.model.use_state=False" || echo "")
    for ts in $TRAIN_STEPS; do [ "${ts%%=*}" = "$task" ] && flag="$flag --config.train.steps=${ts#*=}"; done
    flag="$flag $TRAIN_FLAGS"
    # shellcheck disable=SC2086  # $flag is a list of flags
    train "$task/$method" "$run" $flag
    # SAGE is evaluated twice: with its trained guidance scale, and with guidance off (w = 0: eps(m) alone)
    evals=$([ "$method" = sage ] && echo "sage sage_w0" || echo "$method")
    for ev in $evals; do
      # shellcheck disable=SC2046
      evaluate_method "$ev" "$ev" "$run" $([ "$ev" = sage_w0 ] && echo "--guidance_scale 0")
    done
    seeds=""
    for es in $ENSEMBLE_SEEDS; do [ "${es%%=*}" = "$task" ] && seeds=${es#*=}; done
    if [ "$method" = sage ] && [ -n "$seeds" ]; then
      members=$run
      for seed in ${seeds//,/ }; do
        # shellcheck disable=SC2086
        train "$task/sage, seed $seed" "${run}_seed$seed" $flag --config.seed="$seed"
        members="$members,${run}_seed$seed"
      done
      # as SAGE's run: with its trained guidance scale, and with guidance off
      evaluate_method sage_ens "sage seed ensemble ($members)" "$members" --ensemble_combine "$ENSEMBLE_COMBINE"
      evaluate_method sage_ens_w0 "sage seed ensemble, w = 0 ($members)" "$members" \
        --ensemble_combine "$ENSEMBLE_COMBINE" --guidance_scale 0
    fi
  done
done
# the tables are regenerated; the readings below RESULTS.md's notes mark are kept, and so are the tables,
# datasets and runs whose results OUT does not hold (e.g. after TASKS=sort_blocks into a new OUT)
previous=$RESULTS
[ -f "$previous" ] || previous=RESULTS.md
$PY launch/paper_table.py "$OUT" --keep_notes "$previous" > "$RESULTS.new"
mv "$RESULTS.new" "$RESULTS"
say "wrote $RESULTS"
cat "$RESULTS"
