#!/usr/bin/env bash
# Issue 29's fine-tune goal: 30 s of SHAC from the shipped `pretrained` on each ARM (one core; run it on an
# otherwise idle machine; its task and networks come with it: followable lines, no null-space motion), then 20
# validation episodes beside DLS.
#   bash benchmarks/finetune_pretrained.sh so100 tiago_arm so101 z1      # runs/finetune/ARM
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1
for ARM in "$@"; do
  OUT=runs/finetune/$ARM; rm -rf "$OUT"
  .venv/bin/train --init-from pretrained --robot "$ARM" --algo shac \
    --device cpu --threads 1 --seed 0 --minutes 0.5 --steps 10000000 --num-envs 16 --eval-every 100000000 \
    --checkpoint-every 100000000 --eval-episodes 1 --out "$OUT"
  .venv/bin/evaluate "$OUT" --robot "$ARM" --episodes 20 --targets validation
done
