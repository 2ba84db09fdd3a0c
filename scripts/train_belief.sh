#!/usr/bin/env bash
# Train the belief agent's likelihood for both tracks into the shipped checkpoint folders:
# agl_bench/agents/checkpoints/belief (paper track, synthetic-5x5-v2) and agl_bench/agents/checkpoints/search/belief
# (search track, synthetic-search-8x8-v2, planner beam 8). 3,000 gradient steps each, seed 0,
# weights selected on val, then the temperature on val. About 6 minutes on 2 CPU cores.
# Usage: bash scripts/train_belief.sh
set -euo pipefail
t() { echo "== $(date -u +%H:%M:%S) $*"; /usr/bin/env time -f "   %e s wall, %M KB peak" "$@"; }
t agl-bench train --agent belief --manifest synthetic-5x5-v2 --steps 3000 --seed 0 \
    --out agl_bench/agents/checkpoints/belief --no-resume --quiet
t agl-bench train --agent belief --manifest synthetic-search-8x8-v2 --steps 3000 --seed 0 \
    --out agl_bench/agents/checkpoints/search/belief --no-resume --quiet --options '{"beam": 8}'
# Shipped folders keep the val history (last/progress.json), not the resumable optimiser state.
find agl_bench/agents/checkpoints/belief agl_bench/agents/checkpoints/search/belief -name state.pt -delete
rm -rf agl_bench/agents/checkpoints/belief/logs agl_bench/agents/checkpoints/search/belief/logs
echo "== $(date -u +%H:%M:%S) done"
