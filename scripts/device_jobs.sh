#!/usr/bin/env bash
# GPU jobs of the device sessions (docs/gpu.md): run on the lent machine after the staging calls,
#   bash scripts/device_jobs.sh llc MINUTES [ARGS]       train the LLC in $RUN (default /tmp/llc; ARGS go to
#                                                        train-llc: --resume, --set K=V), export it to $OUT, with the
#                                                        checkpoint slimmed as the slim job does, to carry it on
#                                                        (SLIM=0: not): cat the parts into .llc-run/model_N.pt beside
#                                                        the run's config.json
#   bash scripts/device_jobs.sh llc-carried MINUTES [ARGS]  resume the run carried in .llc-run/ (a slim checkpoint and the
#                                                        run's config.json, from an earlier session's llc job) in $RUN;
#                                                        CARRY=DIR first fills .llc-run/ from a committed folder of
#                                                        parts (models/carry/*: config.json, model_N.pt.part.aa, ...)
#   bash scripts/device_jobs.sh eval-llc                 eval-llc of the newest $RUN checkpoint -> $OUT
#   bash scripts/device_jobs.sh shipped-then-llc MINUTES  eval-llc of the shipped LLC (CPU vs GPU physics: docs/gpu.md),
#                                                        then the fine-tune of it under the 0.5 m fall rule (llc job,
#                                                        RUN=/tmp/llc05) and its eval-llc: what one call should do first
#   bash scripts/device_jobs.sh text MINUTES             first five paper instructions (offline scorer) -> $OUT
#                                                        (LLC=EXPORT: that LLC; TEXT_DIR=DIR: runs there, not /tmp/text;
#                                                        BASELINES=0: no text-baselines, e.g. for a second seed)
#   bash scripts/device_jobs.sh finish MINUTES           eval-llc and text MINUTES side by side
#   bash scripts/device_jobs.sh sweep MINUTES TEXT 'ARGS' ...   train-text runs of one instruction side by side,
#                                                        one per quoted ARGS string, then its baselines -> $OUT
#   bash scripts/device_jobs.sh main MINUTES TEXT [ARGS]   one train-text run alone on the GPU (what `make train-text`
#                                                        runs, timed), then its baselines -> $OUT/main_run.tgz
#   bash scripts/device_jobs.sh ab MINUTES [ARGS]        two llc jobs side by side on one GPU, same ARGS, RUN=/tmp/llcS with
#                                                        A_ARGS='...' and RUN=/tmp/llcD with B_ARGS='...' (each arm's own
#                                                        arguments; B_ARGS must be set, '' for none: with --resume both
#                                                        arms keep their own), then both eval-llc (EVAL=0: not)
#   bash scripts/device_jobs.sh ab-carried MINUTES [ARGS]  the ab job resuming the run carried in .llc-run/ in both
#                                                        arms (A_ARGS / B_ARGS: each arm's --set list, which replaces the
#                                                        carried run's own: repeat what should stay)
#   bash scripts/device_jobs.sh slim                     the newest $RUN checkpoint slimmed (slim-llc) in 15 MB parts and
#                                                        the run's config.json -> $OUT (what llc-carried resumes)
#   bash scripts/device_jobs.sh bench-llc [ARGS]         bench-llc (default 4096 and 16,384 worlds) -> $OUT/bench_llc.json
#   bash scripts/device_jobs.sh bench MINUTES [ARGS]     bench-render, then bench-text with ViT-B/32 (random weights)
#                                                        in the loop, without and with the projection -> $OUT
#                                                        (ARGS go to bench-text: --num-envs N)
#   bash scripts/device_jobs.sh bench-text MINUTES [ARGS]  that bench-text alone
# Logs are trimmed (Warp module lines dropped) and copied to $OUT; results are tarred to stay within 8 files.
set -u
source /tmp/anyskill-env.sh
# MiniLM's files (docs/gpu.md), carried once: `cp -r .dev-minilm /tmp/minilm`
for d in /tmp/minilm "$PWD/.dev-minilm"; do [ -f "$d/model.safetensors" ] && export ANYSKILL_MINILM_DIR=$d && break; done
quiet() { grep -v "^Module \|took .* ms" ; }
tails() { for f in "$1"/*.log; do quiet < "$f" | grep -v "^ \|####\|----" | tail -40 > "$f.tail"; done; }  # log ends, trimmed
carry_in() {  # CARRY=DIR: .llc-run/ from a committed run folder of slim-checkpoint parts (split -b 15M)
  [ -n "${CARRY:-}" ] || return 0
  [ -f "$CARRY/config.json" ] && ls "$CARRY"/model_*.pt.part.aa > /dev/null || { echo "CARRY=$CARRY: no config.json and model_N.pt.part.aa"; exit 2; }
  mkdir -p .llc-run && cp "$CARRY/config.json" .llc-run/
  for p in "$CARRY"/model_*.pt.part.aa; do cat "${p%.aa}".* > ".llc-run/$(basename "${p%.part.aa}")"; done
}
job=$1; shift
RUN=${RUN:-/tmp/llc}; name=$(basename "$RUN")
case $job in
llc)
  minutes=$1; shift
  python -m anyskill.cli train-llc --run-dir "$RUN" --iterations 100000 --max-minutes "$minutes" "$@" 2>&1 | quiet \
    | grep -E "Learning iteration|Mean reward|Mean episode|style|acc_|fall|Total|time budget|resumed|policy and encoder|policy held|Error|error|Traceback" \
    | tail -c 3000000 > "$OUT/${name}_train_$(date +%H%M).log"
  ckpt=$(ls -t "$RUN"/model_*.pt | head -1)
  python -m anyskill.cli export-llc "$ckpt" --out "$RUN.export.pt" 2>&1 | quiet | tail -3
  cp "$RUN.export.pt" "$OUT/${name}_export.pt"
  # the run itself, small enough to bring back (a later session resumes it: llc-carried)
  [ "${SLIM:-1}" = 1 ] && RUN="$RUN" bash "$0" slim
  tar czf "$OUT/${name}_logs.tgz" -C "$RUN" --exclude='*.pt' . ;;
llc-carried)
  minutes=$1; shift
  carry_in
  [ -f .llc-run/config.json ] && ls .llc-run/model_*.pt > /dev/null || { echo "llc-carried: no .llc-run/config.json and model_*.pt"; exit 2; }
  mkdir -p "$RUN" && cp -n .llc-run/* "$RUN/"
  bash "$0" llc "$minutes" --resume "$@" ;;
eval-llc)
  ckpt=$(ls -t "$RUN"/model_*.pt | head -1)
  python -m anyskill.cli eval-llc "$ckpt" --out "$RUN.eval" 2>&1 | quiet | tail -20
  tar czf "$OUT/${name}_eval.tgz" -C "$(dirname "$RUN")" "$name.eval" ;;
text)
  minutes=$1; shift
  llc=${LLC:-$RUN.export.pt}  # the LLC the llc job exported on this machine
  td=${TEXT_DIR:-/tmp/text}  # TEXT_DIR: another folder, e.g. for a second LLC's table on the same machine
  mkdir -p "$td"
  mapfile -t texts < <(grep -v '^#' "$ANYSKILL_DATA/texts/paper_instructions.txt" | head -5)
  for i in "${!texts[@]}"; do  # five runs share the GPU (timings are not single-run timings)
    python -m anyskill.cli train-text "${texts[$i]}" --scorer offline --max-minutes "$minutes" --run-dir "$td/$i" --llc "$llc" "$@" \
      > "$td/$i.log" 2>&1 &
  done
  wait
  if [ "${BASELINES:-1}" != 0 ]; then  # BASELINES=0: not (an earlier table's baselines.json, same LLC and starts)
    for i in "${!texts[@]}"; do
      python -m anyskill.cli text-baselines "${texts[$i]}" --scorer offline --llc "$llc" --out "$td/$i/baselines.json" \
        > "$td/$i.baselines.log" 2>&1 &
    done
    wait
  fi
  tails "$td"
  tar czf "$OUT/$(basename "$td")_runs.tgz" -C "$td" --exclude='model_*.pt' --exclude='*.log' --exclude='states.npz' . ;;
sweep)
  minutes=$1; text=$2; shift 2
  llc=${LLC:-$PWD/models/llc_default.pt}
  mkdir -p /tmp/sweep
  i=0
  for args in "$@"; do  # the runs share the GPU (timings are not single-run timings)
    echo "$args" > "/tmp/sweep/$i.args"
    # shellcheck disable=SC2086
    OMP_NUM_THREADS=3 python -m anyskill.cli train-text "$text" --scorer offline --max-minutes "$minutes" --run-dir "/tmp/sweep/$i" \
      --llc "$llc" $args > "/tmp/sweep/$i.log" 2>&1 &
    i=$((i + 1))
  done
  wait
  python -m anyskill.cli text-baselines "$text" --scorer offline --llc "$llc" --out /tmp/sweep/baselines.json > /tmp/sweep/baselines.log 2>&1
  tails /tmp/sweep
  tar czf "$OUT/sweep_runs.tgz" -C /tmp/sweep --exclude='model_*.pt' --exclude='*.log' --exclude='states.npz' . ;;
main)
  minutes=$1; text=$2; shift 2
  mkdir -p /tmp/main
  start=$(date +%s)
  python -m anyskill.cli train-text "$text" --max-minutes "$minutes" --run-dir /tmp/main/run "$@" > /tmp/main/train.log 2>&1
  echo "{\"train_text_wall_s\": $(( $(date +%s) - start ))}" > /tmp/main/wall.json
  # the baselines on the run's own LLC (an --llc in ARGS): session 39's first try scored them on the shipped one
  llc_arg=$(printf '%s\n' "$@" | { grep -A1 -x -- '--llc' | grep -v -x -- '--llc'; printf '%s\n' "$@" | sed -n 's/^--llc=//p'; } | head -1)
  python -m anyskill.cli text-baselines "$text" --scorer offline --out /tmp/main/baselines.json ${llc_arg:+--llc "$llc_arg"} \
    > /tmp/main/baselines.log 2>&1
  tails /tmp/main
  tar czf "$OUT/main_run.tgz" -C /tmp/main --exclude='model_*.pt' --exclude='*.log' --exclude='states.npz' . ;;  # states: 111 MB at 1024 worlds
slim)
  ckpt=$(ls -t "$RUN"/model_*.pt | head -1)
  slim="/tmp/${name}_$(basename "$ckpt")"
  python -m anyskill.cli slim-llc "$ckpt" --out "$slim" 2>&1 | quiet | tail -1
  split -b 15M "$slim" "$OUT/$(basename "$slim").part."
  cp "$RUN/config.json" "$OUT/${name}_config.json" ;;
bench-llc)
  python -m anyskill.cli bench-llc --out "$OUT/bench_llc.json" "$@" 2>&1 | quiet | tail -8 ;;
bench)
  minutes=$1; shift
  python -m anyskill.cli bench-render --compile-clip --out "$OUT/bench_render.json" 2>&1 | quiet | tail -5
  bash "$0" bench-text "$minutes" "$@" ;;
bench-text)  # bench-text alone (no bench-render), e.g. at more worlds: bench-text 2 --num-envs 4096
  minutes=$1; shift
  python -m anyskill.cli bench-text --scorer clip-untrained --compile-scorer --compare-projection --max-minutes "$minutes" \
    --out "$OUT/bench_text_clip_untrained.json" "$@" 2>&1 | quiet | tail -5 ;;
shipped-then-llc)
  minutes=$1
  python -m anyskill.cli eval-llc models/llc_default.pt --out /tmp/shipped.eval 2>&1 | quiet | grep -v '"clip"\|rank\|fell\|ended_down\|^ *[{}],\?$' | tail -16
  tar czf "$OUT/shipped_eval.tgz" -C /tmp shipped.eval
  RUN=/tmp/llc05 bash "$0" llc "$minutes" --fall-head-height 0.5 --init-from models/llc_default.pt \
    --set algorithm.policy_warmup_updates=20
  RUN=/tmp/llc05 bash "$0" eval-llc ;;
ab)
  minutes=$1; shift
  # session 34's resumed B arm got the old default (--root-velocity differences), was refused and did not train
  : "${B_ARGS?ab: set B_ARGS, the second arm own arguments (empty for none, as on --resume)}"
  nvidia-smi --query-gpu=name --format=csv,noheader
  # shellcheck disable=SC2086
  RUN=/tmp/llcS SLIM=0 bash "$0" llc "$minutes" "$@" ${A_ARGS:-} &  # two runs' files would pass $OUT's 8: no slim checkpoints
  # shellcheck disable=SC2086
  RUN=/tmp/llcD SLIM=0 bash "$0" llc "$minutes" "$@" ${B_ARGS}
  wait
  [ "${EVAL:-1}" = 0 ] && exit 0  # EVAL=0: train only (a later call resumes and evaluates)
  RUN=/tmp/llcS bash "$0" eval-llc > /tmp/llcS.eval.log 2>&1 &
  RUN=/tmp/llcD bash "$0" eval-llc > /tmp/llcD.eval.log 2>&1
  wait
  tail -12 /tmp/llcS.eval.log /tmp/llcD.eval.log ;;
ab-carried)
  carry_in
  [ -f .llc-run/config.json ] && ls .llc-run/model_*.pt > /dev/null || { echo "ab-carried: no .llc-run/config.json and model_*.pt"; exit 2; }
  : "${B_ARGS:?ab-carried: set B_ARGS (the --set list of the second arm)}"
  for r in /tmp/llcS /tmp/llcD; do mkdir -p "$r" && cp -n .llc-run/* "$r/" && chmod u+w "$r"/*; done
  bash "$0" ab "$1" --resume "${@:2}" ;;
finish)
  bash "$0" eval-llc > "$OUT/eval_llc.log" 2>&1 &
  bash "$0" text "$@"
  wait ;;
*) echo "unknown job $job"; exit 2 ;;
esac
