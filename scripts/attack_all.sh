#!/usr/bin/env bash
# Attack every shipped SP and FCP agent with the paper's methods (Random, Random_F, Transfer, ours) plus the ground
# truth, then tabulate (the paper's Figure 4). Usage: scripts/attack_all.sh [agent ids...]  (default: all shipped)
# Documents go to docs/results/attacks/<layout>__<name>/ (attack.json, units.csv, heatmap.html); the table to
# docs/results/attack.md. An agent whose document exists is skipped (delete the folder to redo it). ATTACK_ARGS adds
# options to every `batlab attack` (e.g. ATTACK_ARGS="--threads 1" while a trainer runs).
set -euo pipefail
cd "$(dirname "$0")/.."
agents=("$@")
if [ ${#agents[@]} -eq 0 ]; then
  mapfile -t agents < <(batlab agents --json | python3 -c '
import json, sys
for a in json.load(sys.stdin):
    if a.get("algorithm") in ("sp", "fcp"):
        print(a["id"])')
fi
for agent in "${agents[@]}"; do
  out="docs/results/attacks/${agent/\//__}"
  if [ ! -f "$out/attack.json" ]; then
    echo "$(date -u +%FT%TZ) attacking $agent"
    batlab attack --agent "$agent" --out "$out" --method first-order --method random --method random-f \
      --method transfer --ground-truth ${ATTACK_ARGS:-}
  fi
done
# The table covers every document there, not only this call's agents.
mapfile -t docs < <(ls docs/results/attacks/*/attack.json)
batlab attack-report "${docs[@]}" --out docs/results/attack.md
