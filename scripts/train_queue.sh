#!/usr/bin/env bash
# Train the shipped agents one after another (2 cores: never two at once), skipping finished ones and resuming
# interrupted ones. SP agents first (they are the FCP partners and the transfer attack's sources), one seed of every
# layout before the second and third seeds (so attacks and defenses can run on every layout early), then FCP.
# Usage: nohup scripts/train_queue.sh > runs/queue.log 2>&1 &   (WAIT_PID=N waits for that process to end first)
# Each entry is "<layout> <algo> <seed> [partner seeds]"; FCP entries train against the SP agents of those seeds of
# the same layout (default 0,1,2; coordination_ring uses 0,1,3 and cross 0,2,3 because a seed collapsed there, see
# checkpoints/README.md).
set -uo pipefail
cd "$(dirname "$0")/.."
command -v batlab > /dev/null || { echo "batlab is not on PATH: activate the virtual environment first" >&2; exit 2; }
if [ -n "${WAIT_PID:-}" ]; then while kill -0 "$WAIT_PID" 2> /dev/null; do sleep 20; done; fi
QUEUE=${QUEUE:-"
cross sp 2
double_counters sp 0
matrix sp 0
clear_divider sp 0
cross sp 3
double_rings sp 1
double_counters sp 1
matrix sp 1
clear_divider sp 1
double_rings sp 2
double_counters sp 2
matrix sp 2
clear_divider sp 2
coordination_ring fcp 0 0,1,3
cross fcp 0 0,2,3
double_rings fcp 0
double_counters fcp 0
matrix fcp 0
clear_divider fcp 0
"}
# Per-layout recipe changes (see checkpoints/README.md): with the default entropy bonus 0.01, PPO on double_rings
# settled by 1.4M steps on cooking soups and leaving them on counters for the shaped rewards, never serving; an
# entropy bonus annealed from 0.1 to 0.01 learned to serve. The larger reconstructed layouts get the same schedule.
layout_args() {
  case "$1" in
    double_rings|double_counters|matrix|clear_divider) echo "--ent-start 0.1 --ent-end 0.01" ;;
    *) echo "" ;;
  esac
}
# FCP: pure FCP on coordination_ring scored 0 in self-play at 4M and again at 8M steps (it complements trained
# partners but never plays the whole task; checkpoints/README.md). The queue uses batlab's variant with a quarter of
# the games in self-play (--self-play-share 0.25), 6M steps, entropy bonus falling to 0.
algo_args() {
  case "$1" in
    fcp) echo "--steps 6000000 --shaping-horizon 4500000 --ent-end 0 --self-play-share 0.25" ;;
    *) echo "" ;;
  esac
}
while read -r layout algo seed partner_seeds; do
  [ -z "$layout" ] && continue
  if [ -f "checkpoints/$layout/$algo-s$seed.safetensors" ]; then echo "skip $layout/$algo-s$seed (shipped)"; continue; fi
  run="runs/$layout/$algo-s$seed"; mkdir -p "runs/$layout"
  read -ra extra <<< "$(layout_args "$layout") $(algo_args "$algo")"; [ -f "$run/train_state.safetensors" ] && extra+=(--resume)
  if [ "$algo" = fcp ]; then
    partners=""
    IFS=, read -ra seeds <<< "${partner_seeds:-0,1,2}"
    for s in "${seeds[@]}"; do partners+="${partners:+,}$layout/sp-s$s"; done
    extra+=(--partners "$partners")
  fi
  echo "$(date -u +%FT%TZ) start $layout/$algo-s$seed ${extra[*]}"
  batlab train "$algo" --layout "$layout" --seed "$seed" --bf16 "${extra[@]}" >> "$run.log" 2>&1
  rc=$?
  echo "$(date -u +%FT%TZ) end $layout/$algo-s$seed rc=$rc"
done <<< "$QUEUE"
