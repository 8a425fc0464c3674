#!/usr/bin/env bash
# One 10-minute run of the robot-agnostic GT with generated arms, then zero-shot on the validation arms
# (robots.VALIDATION_ARMS; until issue 26 on all 13 example-robot-data arms: RESULTS.md procedural_arms,
# procedural_arms_replicates, procedural_arms_recipes).
#   bash benchmarks/procedural_recipe.sh RECIPE ARM_SEED TRAIN_SEED [EPISODES] [MINUTES] [ACTOR] [STEPS] [FOLLOW] [NULL] [GAIN]
#   (EPISODES 0: train only; MINUTES, default 10: the time cap beside the STEPS cap, default 400k;
#   ACTOR ugt (joint velocities, default) or ugt-task (hand velocities through each arm's Jacobian);
#   FOLLOW 1: train on lines the arm can follow only, task.followable; the run's name ends in _f;
#   NULL 0: ugt-task without its null-space motion, net.null_space=false; the name ends in _h, hand only;
#   GAIN: ugt-task's initial hand feedback gain net.hand_gain in 1/s, default 0; not 0: the name ends in _kGAIN)
# RECIPE: default (12 arms, the generator's defaults), A (24 arms, 2/3 with 6 joints),
#         B (12 arms, 2/3 with 6 joints, links across parallel axes), C (B with reach 0.6-1.6 m)
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
R=$1; A=$2; S=$3; EP=${4:-20}; MIN=${5:-10}; ACTOR=${6:-ugt}; STEPS=${7:-400000}; FOLLOW=${8:-0}; NULL=${9:-1}; GAIN=${10:-0}
case $R in
  default) GEN="--count 12"; E=60 ;;
  A) GEN="--count 24 --six-share 0.67"; E=81 ;;
  B) GEN="--count 12 --six-share 0.67 --planar-share 1.0"; E=60 ;;
  C) GEN="--count 12 --six-share 0.67 --planar-share 1.0 --reach 0.6 1.6"; E=60 ;;
  *) echo "RECIPE must be default, A, B or C, got '$R'" >&2; exit 2 ;;
esac
OUT=runs/procedural/recipe_${R}_a${A}_s${S}${ACTOR#ugt}; [ "$STEPS" = 400000 ] || OUT=${OUT}_$STEPS
TASK=(--task tracking); [ "$FOLLOW" = 1 ] && { TASK+=(--set task.followable=true); OUT=${OUT}_f; }
[ "$NULL" = 0 ] && { TASK+=(--set net.null_space=false); OUT=${OUT}_h; }
[ "$GAIN" = 0 ] || { TASK+=(--set net.hand_gain="$GAIN"); OUT=${OUT}_k$GAIN; }
mkdir -p "$OUT"
ARMS=$(.venv/bin/python -m robots.procedural "$OUT/arms" $GEN --seed "$A")
.venv/bin/python -m tools.train --preset quick --actor "$ACTOR" --algo shac "${TASK[@]}" --device cpu --threads 1 --seed "$S" \
    --robot "iiwa,panda,ur5,$ARMS" --num-envs $E --steps "$STEPS" --minutes $MIN --eval-every 100000000 \
    --checkpoint-every 100000000 --eval-episodes 2 --out "$OUT/multi"
[ "$EP" -gt 0 ] || exit 0
.venv/bin/python -m tools.evaluate "$OUT/multi" --episodes "$EP" \
    --robot "$(.venv/bin/python -c "import robots; print(','.join(robots.VALIDATION_ARMS))")"  # test arms: final reports only
