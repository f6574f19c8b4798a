#!/usr/bin/env bash
# Training, benchmark and evaluation runs on a leased offline GPU machine (the device tool), fed from
# this checkout. The packed wheels and kernel cache live in .whl/ and .aot/ (add both to
# .git/info/exclude).
#
# Here (CPU, project root, the project's venv active):
#   bash benchmarks/gpu_session.sh pack     # the wheels as .whl/q1..q3 (33 MB parts: one part and
#                                           # the tracked tree fit one 64 MiB carry) and the sm_90
#                                           # kernel cache of the training and evaluation runs as
#                                           # .aot/wc.tar.xz (benchmarks/aot_cache.py), ~10 min
#   bash benchmarks/gpu_session.sh aot      # only the kernel cache, after kernel changes
# There, three calls in quick succession (the machine keeps /tmp while warm):
#   1. mkdir -p /tmp/w && cp .whl/q1/* /tmp/w/                          carry [".whl/q1"]
#   2. cp .whl/q2/* /tmp/w/                                             carry [".whl/q2"]
#   3. cp .whl/q3/* /tmp/w/ && VARS... bash benchmarks/gpu_session.sh run   carry [".whl/q3", ".aot/wc.tar.xz"]
# Later calls on the same warm machine: VARS... bash benchmarks/gpu_session.sh run (carry nothing).
#
# `run` installs the wheels into /tmp/site once, unpacks the kernel cache once, then does what the
# variables ask, in this order, and leaves its logs in $OUT/logs.tgz:
#   BENCH=1            benchmarks/bench_training.py --num-envs ${BENCH_ENVS:-4096} --iterations
#                      ${BENCH_IT:-9} --variants ${BENCH_VARIANTS:-none ours} (paper preset)
#   TRAIN_S=SECONDS    one chunk of scripts/train_chunk.py (the run's state in /tmp/state, carried
#                      back as $OUT/chunk); ITERS (total iterations), TRAIN_ARGS (train.py
#                      arguments of a new run); STATE=DIR: a returned chunk folder carried in
#                      (run.tar.*), the run to resume on a fresh machine (else /tmp/state is empty
#                      there and a new run starts); carry DIR in a call of its own after the three
#                      install calls (a ~29 MB chunk does not fit beside the tree and a wheel part)
#   FT="ARGS"          scripts/finetune_dynamics.py ARGS --out /tmp/ft --rollouts /tmp/ft_rollouts.pt
#                      (the new models in /tmp/ft/models, kept while the machine is warm; its results
#                      and planner files in $OUT/ft.tgz)
#   FT2="ARGS"         the same into /tmp/ft2 ($OUT/ft2.tgz), reusing FT's rollouts where the settings match
#   EV1, EV2, EV3      scripts/evaluate.py arguments, each run in turn (@LAST: the newest checkpoint
#                      of the chunk's run; @RUN: that run's folder, e.g. @RUN/model_300.pt for a
#                      checkpoint kept by --train save_interval=100 on this warm machine; @FT, @FT2:
#                      /tmp/ft/models, /tmp/ft2/models); results in $OUT/ev1..3
#   FRONTIER="ARGS"    benchmarks/curriculum_survival.py ARGS (@LAST as for EV1): survival on every type
#                      and row of the curriculum; results in $OUT/frontier
#   SHIP=1             scripts/ship_checkpoint.py @LAST: the chunk's newest checkpoint as the small shipped
#                      files (no optimizer state), $OUT/ship.tgz (a checkpoint with its optimizers is
#                      over $OUT's 16 MiB per file)
#   DIST="1 2"         benchmarks/bench_distributed.py --gpus $DIST (multi-GPU kinds)
#   PLANNER=1          scripts/bench_planner.py ${PLANNER_ARGS}
#   FUSED="ARGS"       benchmarks/bench_fused_mlp.py ARGS (the fused MLP passes against the layer path)
set -u
cd "$(dirname "$0")/.."
cmd=${1:-}

case "$cmd" in
pack)
  pins=$(python - <<'EOF'
import importlib.metadata as md
names = ["warp-lang", "newton", "mujoco-warp", "mujoco-core", "rsl-rl-lib", "tensordict"]
print(" ".join(f"{n}=={md.version(n)}" for n in names))
EOF
) || { echo "pack: run it with the project's venv active" >&2; exit 2; }
  bash ../shared/tools/device-wheels.sh $pins trimesh absl-py etils GitPython gitdb smmap cloudpickle pyvers \
      importlib_resources zipp tqdm || exit 1
  tmp=$(mktemp -d)
  cat .whl/p1/sitepart_* .whl/p2/sitepart_* > "$tmp/site.tar.xz"
  rm -rf .whl/q1 .whl/q2 .whl/q3 && mkdir -p .whl/q1 .whl/q2 .whl/q3
  split -b 33M -d -a 2 "$tmp/site.tar.xz" "$tmp/sitepart_"
  mv "$tmp/sitepart_00" .whl/q1/ && mv "$tmp/sitepart_01" .whl/q2/ && mv "$tmp"/sitepart_0[2-9] .whl/q3/
  cp .whl/p2/install.sh .whl/q1/
  rm -rf "$tmp" .whl/p1 .whl/p2
  bash benchmarks/gpu_session.sh aot
  ;;
aot)
  mkdir -p .aot && rm -rf .aot/wc
  WARP_CACHE_PATH=$PWD/.aot/wc python benchmarks/aot_cache.py bench_training.py --num-envs 4 --iterations 2 \
      --warmup 1 --num-steps-per-env 8 --variants none ours || exit 1
  WARP_CACHE_PATH=$PWD/.aot/wc python benchmarks/aot_cache.py evaluate.py --methods policy mpc:ours mpc:delan mpc:onn \
      mpc:lnn_forward mpc:lnn_inverse mpc:com_lnn --num-envs 2 \
      --seconds 0.2 --prediction-steps 5 --horizon 2 --terrains flat stairs_16 || exit 1
  ( cd .aot/wc && find . -type f ! -name '*.o' ! -name '*.cpp' -print0 | tar cf - --null -T - ) | xz -T0 -6 \
      > .aot/wc.tar.xz
  du -sh .whl/q1 .whl/q2 .whl/q3 .aot/wc.tar.xz
  ;;
run)
  export PYTHONPATH=/tmp/site${PYTHONPATH:+:$PYTHONPATH}
  export WARP_CACHE_PATH=/tmp/wc
  OUT=${OUT:-/tmp/out}
  mkdir -p "$OUT" /tmp/logs /tmp/wc /tmp/state
  T0=$(date +%s)
  if [ ! -f /tmp/site/.ok ]; then bash /tmp/w/install.sh && touch /tmp/site/.ok || exit 3; fi
  if [ -f .aot/wc.tar.xz ] && [ ! -f /tmp/wc/.unpacked ]; then
    tar xJf .aot/wc.tar.xz -C /tmp/wc && touch /tmp/wc/.unpacked
  fi
  echo "setup $(( $(date +%s) - T0 )) s"
  nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader
  B=(python benchmarks/_bootstrap.py)
  step() {  # step NAME COMMAND...: run, log, report
    local name=$1; shift
    local t=$(date +%s)
    "$@" > "/tmp/logs/$name.log" 2>&1
    local rc=$?
    echo "== $name rc=$rc $(( $(date +%s) - t )) s"
    grep -v "^Module \|^Warp " "/tmp/logs/$name.log" | tail -n 25
    return $rc
  }
  if [ -n "${BENCH:-}" ]; then
    step bench "${B[@]}" benchmarks/bench_training.py --num-envs "${BENCH_ENVS:-4096}" --iterations "${BENCH_IT:-9}" \
        --warmup 3 --variants ${BENCH_VARIANTS:-none ours} --preset paper --out "$OUT/bench"
  fi
  if [ -n "${TRAIN_S:-}" ]; then
    if [ -n "${STATE:-}" ]; then
      ls "$STATE"/run.tar.part* > /dev/null 2>&1 || { echo "STATE=$STATE: no run.tar.part* there" >&2; exit 4; }
      rm -rf /tmp/state/* && cp "$STATE"/run.tar.* /tmp/state/
    fi
    if step train "${B[@]}" scripts/train_chunk.py run --state /tmp/state --out "$OUT/chunk" --time-limit "$TRAIN_S" \
        --iterations "${ITERS:-100000}" -- ${TRAIN_ARGS:-}; then
      rm -rf /tmp/state/* && cp "$OUT"/chunk/* /tmp/state/
    fi
  fi
  for f in ft ft2; do
    v=${f^^}; a=${!v:-}
    [ -n "$a" ] || continue
    rm -rf "/tmp/$f"
    [ "$f" = ft ] && rm -f /tmp/ft_rollouts.pt  # FT records afresh; FT2 reuses its rollouts
    step "$f" "${B[@]}" scripts/finetune_dynamics.py $a --out "/tmp/$f" --rollouts /tmp/ft_rollouts.pt
    ( cd "/tmp/$f" && tar czf "$OUT/$f.tgz" --exclude='models/[!cp]*' --exclude='models/policy.pt' . )
  done
  last=$(ls -t /tmp/pepc_chunk/*/model_*.pt 2>/dev/null | head -n 1)  # @LAST: the chunk's newest checkpoint
  for i in 1 2 3; do
    v=EV$i; a=${!v:-}
    [ -n "$a" ] || continue
    a=${a//@LAST/$last}
    a=${a//@RUN/${last%/*}}
    a=${a//@FT2//tmp/ft2/models}
    step "ev$i" "${B[@]}" scripts/evaluate.py ${a//@FT//tmp/ft/models} --no-progress --out "$OUT/ev$i"
  done
  if [ -n "${FRONTIER:-}" ]; then
    step frontier "${B[@]}" benchmarks/curriculum_survival.py ${FRONTIER//@LAST/$last} --no-progress --out "$OUT/frontier"
  fi
  if [ -n "${SHIP:-}" ]; then
    if [ -z "$last" ]; then
      echo "SHIP=1: no checkpoint of a chunk in /tmp/pepc_chunk" >&2
    else
      gpu=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -n 1)
      rm -rf /tmp/ship
      step ship "${B[@]}" scripts/ship_checkpoint.py "$last" --out /tmp/ship --card device="$gpu" \
          && tar czf "$OUT/ship.tgz" -C /tmp ship
    fi
  fi
  if [ -n "${DIST:-}" ]; then
    export NCCL_NVLS_ENABLE=0  # NVLink multicast stays off
    step dist "${B[@]}" benchmarks/bench_distributed.py --gpus $DIST --out "$OUT/dist"
  fi
  if [ -n "${PLANNER:-}" ]; then
    step planner "${B[@]}" scripts/bench_planner.py --out "$OUT/planner" ${PLANNER_ARGS:-}
  fi
  if [ -n "${FUSED:-}" ]; then
    step fused "${B[@]}" benchmarks/bench_fused_mlp.py --out "$OUT/fused" $FUSED
  fi
  tar czf "$OUT/logs.tgz" -C /tmp logs
  echo "total $(( $(date +%s) - T0 )) s"
  ;;
*)
  echo "usage: bash benchmarks/gpu_session.sh pack|run (see the header)" >&2
  exit 2
  ;;
esac
