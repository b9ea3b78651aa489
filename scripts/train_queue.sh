#!/usr/bin/env bash
# Train, attack and defend the shipped agents one job after another (2 cores: never two at once), skipping finished
# jobs and resuming interrupted ones. SP agents first (they are the FCP partners and the transfer attack's sources),
# one seed of every layout before the second and third seeds, then FCP, then every agent's attacks (issue 4) and the
# defenses (issue 5). Edit this file by writing a new one and renaming it over this one: bash reads a running script
# as it goes.
# Usage: nohup scripts/train_queue.sh > runs/queue.log 2>&1 &   (WAIT_PID=N waits for that process to end first)
# Entries, one per line, each skipped when its result exists and resumed when interrupted:
#   <layout> sp|fcp <seed> [partner seeds]   train an agent; FCP trains against the SP agents of those seeds of the
#                                            same layout (default 0,1,2; coordination_ring uses 0,1,3 and cross 0,2,3
#                                            because a seed collapsed there, see checkpoints/README.md)
#   attack <agent>                           scripts/attack_all.sh <agent>: the paper's attacks + ground truth
#   defend <method> <agent> [options]        batlab defend <method> --agent <agent> [options]
#   report-defense                           batlab reproduce defense (docs/results/defense.md)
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
attack coordination_ring/sp-s0
attack coordination_ring/sp-s1
attack coordination_ring/sp-s3
attack coordination_ring/fcp-s0
attack cross/sp-s0
attack cross/sp-s2
attack cross/sp-s3
attack cross/fcp-s0
attack double_rings/sp-s0
attack double_rings/sp-s1
attack double_rings/sp-s2
attack double_rings/fcp-s0
attack double_counters/sp-s0
attack double_counters/sp-s1
attack double_counters/sp-s2
attack double_counters/fcp-s0
attack matrix/sp-s0
attack matrix/sp-s1
attack matrix/sp-s2
attack matrix/fcp-s0
attack clear_divider/sp-s0
attack clear_divider/sp-s1
attack clear_divider/sp-s2
attack clear_divider/fcp-s0
defend bat coordination_ring/sp-s0
defend bat coordination_ring/fcp-s0
defend extra coordination_ring/sp-s0
defend divstart coordination_ring/sp-s0
defend bat cross/sp-s0
defend bat cross/fcp-s0
defend extra cross/sp-s0
defend divstart cross/sp-s0
defend bat double_rings/sp-s0
defend bat double_rings/fcp-s0
defend extra double_rings/sp-s0
defend divstart double_rings/sp-s0
defend bat double_counters/sp-s0
defend bat double_counters/fcp-s0
defend extra double_counters/sp-s0
defend divstart double_counters/sp-s0
defend bat matrix/sp-s0
defend bat matrix/fcp-s0
defend extra matrix/sp-s0
defend divstart matrix/sp-s0
defend bat clear_divider/sp-s0
defend bat clear_divider/fcp-s0
defend extra clear_divider/sp-s0
defend divstart clear_divider/sp-s0
defend radial coordination_ring/sp-s0 --steps 4000000
defend radial cross/sp-s0 --steps 4000000
defend radial double_rings/sp-s0 --steps 4000000
defend radial double_counters/sp-s0 --steps 4000000
defend radial matrix/sp-s0 --steps 4000000
defend radial clear_divider/sp-s0 --steps 4000000
report-defense
"}
# Per-layout recipe changes (see checkpoints/README.md): with the default entropy bonus 0.01, PPO on double_rings
# settled by 1.4M steps on cooking soups and leaving them on counters for the shaped rewards, never serving; an
# entropy bonus annealed from 0.1 to 0.01 learned to serve. The larger reconstructed layouts get the same schedule.
# double_counters gets 6M steps: random actions earn a shaped reward in 3% of its games (double_rings 13%,
# coordination_ring 88%; scripts/exploration_rate.py), seed 0 first scored at 2.9M steps and served 25-37 per 400 steps when shaping ended at 3M;
# it was resumed with --steps 6000000 at 3.1M.
layout_args() {
  case "$1" in
    double_counters) echo "--ent-start 0.1 --ent-end 0.01 --steps 6000000" ;;
    double_rings|matrix|clear_divider) echo "--ent-start 0.1 --ent-end 0.01" ;;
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
run_entry() {  # run_entry NAME LOG COMMAND...: the command's output to LOG, "start" / "end rc=N" lines here
  local name=$1 log=$2; shift 2
  echo "$(date -u +%FT%TZ) start $name $*"
  "$@" >> "$log" 2>&1
  local rc=$?  # before any other expansion: $(date) would reset it
  echo "$(date -u +%FT%TZ) end $name rc=$rc"
}
while read -r first second third rest; do
  [ -z "$first" ] && continue
  case "$first" in
    attack)
      if [ -f "docs/results/attacks/${second/\//__}/attack.json" ]; then echo "skip attack $second (done)"; continue; fi
      run_entry "attack $second" runs/attack_all.log scripts/attack_all.sh "$second"
      continue ;;
    defend)
      layout=${third%%/*}; name=${third#*/}
      if [ -f "checkpoints/$layout/${second}_$name.safetensors" ]; then echo "skip $second $third (shipped)"; continue; fi
      read -ra options <<< "$rest"
      mkdir -p runs/defense
      run_entry "defend $second $third" "runs/defense/${layout}__${second}_$name.log" \
        batlab defend "$second" --agent "$third" --bf16 "${options[@]}"
      continue ;;
    report-defense)
      run_entry report-defense runs/defense/report.log batlab reproduce defense --out docs/results/defense.md
      continue ;;
  esac
  layout=$first algo=$second seed=$third partner_seeds=$rest
  if [ -f "checkpoints/$layout/$algo-s$seed.safetensors" ]; then echo "skip $layout/$algo-s$seed (shipped)"; continue; fi
  run="runs/$layout/$algo-s$seed"; mkdir -p "runs/$layout"
  read -ra extra <<< "$(layout_args "$layout") $(algo_args "$algo")"; [ -f "$run/train_state.safetensors" ] && extra+=(--resume)
  if [ "$algo" = fcp ]; then
    partners=""
    IFS=, read -ra seeds <<< "${partner_seeds:-0,1,2}"
    for s in "${seeds[@]}"; do partners+="${partners:+,}$layout/sp-s$s"; done
    extra+=(--partners "$partners")
  fi
  run_entry "$layout/$algo-s$seed" "$run.log" batlab train "$algo" --layout "$layout" --seed "$seed" --bf16 "${extra[@]}"
done <<< "$QUEUE"
