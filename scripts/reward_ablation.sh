#!/usr/bin/env bash
# The reward-variant ablation (issue 4): the instruction table (scripts/text_table.sh) once per text reward
# (train-text --reward NAME), two variants' tables side by side (one run each at a time), every run scored by the
# same measure (the scorer's plain cosine; the variant changes only what PPO is rewarded with).
#   bash scripts/reward_ablation.sh N -- extra train-text args (e.g. --device cpu --num-envs 16 --max-minutes 8)
# VARIANTS='projection clip_s ...' (default: the four besides cosine, whose runs are the tables of the README);
# ROOT=folder (default runs/reward_ablation) gets one folder per variant; BASELINES=folder goes to text_table.sh
# (its <i>/baselines.json of the same LLC, starts and worlds are used, not scored again).
set -eu
n=${1:-3}; shift $(( $# > 0 ? 1 : 0 )); [ "${1:-}" = "--" ] && shift
root=${ROOT:-runs/reward_ablation}
read -r -a variants <<< "${VARIANTS:-projection clip_s avgpool velocity_bonus}"
one() {
  local v=$1; shift
  mkdir -p "$root/$v"
  ROOT="$root/$v" bash scripts/text_table.sh "$n" 1 -- --reward "$v" "$@" > "$root/$v.out" 2>&1
}
for ((k = 0; k < ${#variants[@]}; k += 2)); do
  one "${variants[$k]}" "$@" &
  [ $((k + 1)) -lt ${#variants[@]} ] && one "${variants[$((k + 1))]}" "$@" &
  wait
done
for v in "${variants[@]}"; do echo "## --reward $v"; tail -n "$((n + 2))" "$root/$v.out" | grep '^|'; done
