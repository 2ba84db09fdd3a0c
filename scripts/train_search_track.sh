#!/usr/bin/env bash
# Train every learned agent for the search track (synthetic-search-8x8-v2, world v2, B = 14)
# into agl_bench/agents/checkpoints/search/, with the paper track's experience budgets: 344,064
# environment steps for PPO, AiRLoc and every GOMAA-Geo planner, 1,500 GASP steps (600 for the
# goal-blind GASP), 160 DiT gradient steps; checkpoints selected on val only, seed 0.
# Usage: bash scripts/train_search_track.sh   (about an hour on 2 CPU cores)
set -euo pipefail
M=synthetic-search-8x8-v2
OUT=agl_bench/agents/checkpoints/search
RUNS=${RUNS:-runs/search}
GASP='"backbone_config": {"n_embd": 64, "n_layer": 2, "n_head": 4}'
mkdir -p "$OUT" "$RUNS"
t() { echo "== $(date -u +%H:%M:%S) $*"; /usr/bin/env time -f "   %e s wall, %M KB peak" "$@"; }

t agl-bench train --agent ppo --manifest $M --steps 344064 --eval-every 57344 --seed 0 --out $OUT/ppo
t agl-bench train --agent airloc --manifest $M --steps 344064 --seed 0 --out $OUT/airloc
t agl-bench train --agent dit --manifest $M --steps 160 --eval-every 80 --seed 0 --out $OUT/dit
t agl-bench train --agent gomaa --manifest $M --steps 24576 --eval-every 12288 --seed 0 \
    --out $RUNS/gomaa-gasp --options "{$GASP, \"gasp_steps\": 1500, \"gasp_eval_every\": 300}"
t agl-bench train --agent gomaa --manifest $M --stage planner --steps 344064 --eval-every 57344 \
    --seed 0 --out $OUT/gomaa --options "{\"gasp_from\": \"$RUNS/gomaa-gasp/gasp\"}"
cp -r $RUNS/gomaa-gasp/gasp $OUT/gomaa/gasp
t agl-bench train --agent gomaa-goalblind --manifest $M --stage gasp --seed 0 \
    --out $RUNS/gomaa-goalblind-gasp --options "{$GASP, \"gasp_steps\": 600, \"gasp_eval_every\": 300}"
t agl-bench train --agent gomaa-goalblind --manifest $M --stage planner --steps 344064 \
    --eval-every 57344 --seed 0 --out $OUT/gomaa-goalblind \
    --options "{\"gasp_from\": \"$RUNS/gomaa-goalblind-gasp/gasp\"}"
cp -r $RUNS/gomaa-goalblind-gasp/gasp $OUT/gomaa-goalblind/gasp
for variant in gomaa-sparse gomaa-nohistory; do
  t agl-bench train --agent $variant --manifest $M --steps 344064 --eval-every 57344 --seed 0 \
      --out $OUT/$variant --options "{\"gasp_from\": \"$RUNS/gomaa-gasp/gasp\"}"
done
# Shipped folders keep the val history (last/progress.json), not the resumable optimiser state.
find $OUT -name state.pt -delete
echo "== $(date -u +%H:%M:%S) done"
