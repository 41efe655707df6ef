#!/usr/bin/env bash
# The README's instruction table: train-text on the first N paper instructions (offline scorer),
# then the two baselines with the same measure, into runs/text_table/<i>/.
#   bash scripts/text_table.sh [N=5] [PARALLEL=2] -- extra train-text args (e.g. --device cpu --num-envs 16 --max-minutes 4)
# TEXTS=file takes the instructions from that file (one a line, # comments) instead of the paper's first N;
# a line "TEXT<tab>SCENE" trains and scores that instruction in an interaction scene (--scene SCENE).
# ROOT=folder writes elsewhere; a <i>/baselines.json already there is kept (the baselines depend only on the
# instruction, the LLC and its action noise, the starts, the number of worlds and the fall rule, not on the HLC's
# settings: a --llc-action-std run needs its own ROOT). BASELINES=folder: a <i>/baselines.json there (an earlier ROOT of
# the same LLC, starts and worlds) is used where ROOT has none, so it is not scored again.
set -eu
n=${1:-5}; par=${2:-2}; shift $(( $# >= 2 ? 2 : $# )); [ "${1:-}" = "--" ] && shift
root=${ROOT:-runs/text_table}
mkdir -p $root
mapfile -t texts < <(grep -v '^#' "${TEXTS:-${ANYSKILL_DATA:-../shared/data}/texts/paper_instructions.txt}" | head -"$n")
run_one() {
  local i=$1 line=$2; shift 2
  local t=${line%%$'\t'*} scene=()
  [ "$t" != "$line" ] && scene=(--scene "${line#*$'\t'}")
  local keep="$root/$i.baselines.json"  # train-text moves an earlier run in $root/$i aside, baselines with it
  [ -f "$root/$i/baselines.json" ] && cp "$root/$i/baselines.json" "$keep"
  [ ! -f "$keep" ] && [ -n "${BASELINES:-}" ] && [ -f "$BASELINES/$i/baselines.json" ] && cp "$BASELINES/$i/baselines.json" "$keep"
  OMP_NUM_THREADS=1 python -m anyskill.cli train-text "$t" --scorer offline --run-dir "$root/$i" "${scene[@]}" "$@" > "$root/$i.log" 2>&1
  [ -f "$keep" ] && [ ! -f "$root/$i/baselines.json" ] && mv "$keep" "$root/$i/baselines.json"
  rm -f "$keep"
  [ -f "$root/$i/baselines.json" ] && return
  OMP_NUM_THREADS=1 python -m anyskill.cli text-baselines "$t" --scorer offline --out "$root/$i/baselines.json" "${scene[@]}" \
    $(printf '%s\n' "$@" | grep -A1 -E '^--(device|num-envs|llc|fall-head-height|llc-action-std)$' | grep -v -- '^--$' | tr '\n' ' ') >> "$root/$i.log" 2>&1
}
for i in "${!texts[@]}"; do
  run_one "$i" "${texts[$i]}" "$@" &
  while [ "$(jobs -rp | wc -l)" -ge "$par" ]; do sleep 5; done
done
wait
python scripts/text_table.py $root
