#!/usr/bin/env bash
# Attack shipped SP and FCP agents with the paper's methods (Random, Random_F, Transfer, ours), the black-box search
# attack and the ground truth, then tabulate (the paper's Figure 4). Usage: scripts/attack_all.sh [agent ids...]
# Documents go to docs/results/attacks/<layout>__<name>/ (attack.json, units.csv, heatmap.html); the table to
# docs/results/attack.md. With no ids: every shipped agent whose document does not exist yet; agents named are
# attacked whether or not they have one. ATTACK_ARGS adds options to every `batlab attack` (e.g. "--threads 1").
set -euo pipefail
cd "$(dirname "$0")/.."
agents=("$@")
if [ ${#agents[@]} -eq 0 ]; then
  mapfile -t agents < <(batlab agents --json | python3 -c '
import json, os, sys
for a in json.load(sys.stdin):
    folder = "docs/results/attacks/" + a["id"].replace("/", "__")
    if a.get("algorithm") in ("sp", "fcp") and not os.path.exists(folder + "/attack.json"):
        print(a["id"])')
fi
for agent in "${agents[@]}"; do
  echo "$(date -u +%FT%TZ) attacking $agent"
  batlab attack --agent "$agent" --out "docs/results/attacks/${agent/\//__}" --method first-order --method random \
    --method random-f --method transfer --method search --ground-truth ${ATTACK_ARGS:-}
done
# The table covers every document there, not only this call's agents.
mapfile -t docs < <(ls docs/results/attacks/*/attack.json)
batlab attack-report "${docs[@]}" --out docs/results/attack.md
