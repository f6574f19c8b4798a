#!/usr/bin/env bash
# Side-by-side GPU timings of this checkout against earlier commits, on a leased offline GPU machine
# (see ../shared/tools/device-wheels.sh and the device tool's README for how such a machine is fed).
#
# Here (CPU, in the project root; .ab/ and .whl/ are ignored by git):
#   bash benchmarks/gpu_ab.sh pack-warp                 # warp-lang without its CPU compiler, xz, 3 parts:
#                                                    #   .whl/m1, m2 (28 MB each), m3 (+ install_min.sh):
#                                                    #   each part, .ab and the tracked tree (20 MB) must fit
#                                                    #   one carry (64 MiB)
#   bash benchmarks/gpu_ab.sh prepare 07a03cb fef3203   # source trees .ab/t_<commit> (baselines, in order)
#   bash benchmarks/gpu_ab.sh aot                       # optional: sm_90 cubins of HEAD's and the trees'
#                                                    #   kernels into .ab/wc.tgz (benchmarks/aot_cache.py)
# There, three calls in quick succession (the machine keeps /tmp while warm):
#   1. mkdir -p /tmp/w && cp .whl/m1/* /tmp/w/                        carry [".whl/m1"]
#   2. cp .whl/m2/* /tmp/w/                                           carry [".whl/m2"]
#   3. cp .whl/m3/* /tmp/w/ && bash /tmp/w/install_min.sh && LIMIT=540 bash benchmarks/gpu_ab.sh run
#                                                                     carry [".whl/m3", ".ab"]
# `run` times, in priority order and only while LIMIT seconds allow (a step that finished in an
# earlier call on the same machine is skipped): HEAD's Dreamer rollout (B = 1, 16; H = 16; with its
# difference from the layer path); the B = 1 planner step (H = 8, 16; float16 on cuBLAS) of HEAD and
# the first baseline, alternated twice, with the last baseline's rollout after the first pair; the issue's three B = 1 targets in one run; CUPTI traces; the
# evaluation kernels; B = 4096, H = 8 of HEAD and the first baseline; the rollout's phase stamps.
# ONLY="name ..." runs just the named steps (in the script's order), e.g. ONLY="planner_head_1 planner_base_1 grid_f16
# grid_tf32": the A/B pair, then HEAD's targets grid (B = 1, 4096; H = 8, 16; Warp, CUDA-graph and eager
# PyTorch, forward lnn_forward) at float16 storage and at TF32.
# Logs, CSVs and summary.txt go to $OUT (the device tool returns it), with the kernel cache as
# wc.tgz to carry back as .ab/wc.tgz next time.
set -u
cd "$(dirname "$0")/.."
AB=.ab
cmd=${1:-}
shift || true

case "$cmd" in
pack-warp)
  version=${1:-$(python3 -c "import warp; print(warp.config.version)" 2>/dev/null || echo 1.20.1)}
  tmp=$(mktemp -d)
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
      --platform manylinux_2_28_x86_64 -d "$tmp" "warp-lang==$version" || exit 1
  ( cd "$tmp" && python3 -m zipfile -e ./*.whl x && cd x \
      && rm -rf warp/bin/warp-clang.so warp/examples warp/tests \
      && tar cf - warp warp_lang-*.dist-info | xz -T0 -6 > ../warp_min.tar.xz ) || exit 1
  rm -rf .whl/m1 .whl/m2 .whl/m3 && mkdir -p .whl/m1 .whl/m2 .whl/m3
  split -b 28M -d -a 2 "$tmp/warp_min.tar.xz" "$tmp/wmin_"
  mv "$tmp/wmin_00" .whl/m1/ && mv "$tmp/wmin_01" .whl/m2/ && mv "$tmp"/wmin_0[2-9] .whl/m3/
  cat > .whl/m3/install_min.sh <<'EOF'
set -e
cd /tmp/w
mkdir -p /tmp/site
cat wmin_* | xz -d -T0 | tar x -C /tmp/site && rm -f wmin_*
echo "installed into /tmp/site: $(ls /tmp/site | tr '\n' ' ')"
EOF
  rm -rf "$tmp"
  du -sh .whl/m1 .whl/m2 .whl/m3
  ;;
prepare)
  [ $# -gt 0 ] || { echo "prepare: name at least one commit" >&2; exit 2; }
  rm -rf "$AB"/t_* && mkdir -p "$AB"
  for c in "$@"; do
    git rev-parse --verify -q "$c^{commit}" > /dev/null || { echo "prepare: no commit $c" >&2; exit 2; }
    mkdir -p "$AB/t_$c" && git archive "$c" $(git ls-tree --name-only "$c" pepc_warp kernels terrains scripts benchmarks) \
        | tar x -C "$AB/t_$c"
  done
  printf '%s\n' "$@" > "$AB/baselines"
  echo "baselines: $* (HEAD $(git rev-parse --short HEAD)); $(du -sh "$AB" | cut -f1)"
  ;;
aot)
  export WARP_CACHE_PATH=$PWD/$AB/wc
  for t in . $(sed "s|^|$AB/t_|" "$AB/baselines"); do
    python benchmarks/aot_cache.py --tree "$t" bench_dreamer.py --robots 1 --horizons 16 --grids 0 \
        --repeats 1 --warmup 0 || exit 1
    python benchmarks/aot_cache.py --tree "$t" bench_planner.py --horizons 8 --robots 1 \
        --methods inverse_warp forward_lnn_forward --precision float16 --repeats 1 --warmup 0 \
        --budget-s 0.1 --max-points 4240 || exit 1  # H * S of B = 1, H = 8: earlier trees' side studies stay small
  done
  python benchmarks/aot_cache.py bench_planner.py --horizons 8 --robots 1 --methods inverse_warp forward_lnn_forward \
      --precision tf32 --repeats 1 --warmup 0 --budget-s 0.1 || exit 1
  tar czf "$AB/wc.tgz" --exclude="*.o" --exclude="*.cpp" -C "$AB/wc" . && du -sh "$AB/wc.tgz"  # the cubins alone
  ;;
run)
  export PYTHONPATH=/tmp/site${PYTHONPATH:+:$PYTHONPATH}
  export WARP_CACHE_PATH=/tmp/wc
  mkdir -p /tmp/wc /tmp/ab_done
  if [ -f "$AB/wc.tgz" ] && [ ! -f /tmp/wc/.unpacked ]; then tar xzf "$AB/wc.tgz" -C /tmp/wc && touch /tmp/wc/.unpacked; fi
  OUT=${OUT:-/tmp/ab_out}
  mkdir -p "$OUT"
  LIMIT=${LIMIT:-540}
  T0=$(date +%s)
  SUMMARY=$OUT/summary.txt
  R=$PWD
  mapfile -t BASE < "$AB/baselines"
  FIRST=$R/$AB/t_${BASE[0]}
  LAST=$R/$AB/t_${BASE[${#BASE[@]}-1]}
  step() {  # step NAME MIN_SECONDS_LEFT TIMEOUT TREE SCRIPT ARGS... (SCRIPT's name, in benchmarks/ or scripts/)
    local name=$1 need=$2 to=$3 tree=$4 script=$5; shift 5
    local run=(python "benchmarks/_bootstrap.py")  # a tree without it (earlier commits) bootstraps in each script
    [ -f "$tree/benchmarks/_bootstrap.py" ] || run=(python)
    if [ -f "$tree/benchmarks/$script" ]; then script=benchmarks/$script; else script=scripts/$script; fi
    if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]]; then return; fi
    if [ -f "/tmp/ab_done/$name" ]; then echo "done before: $name" | tee -a "$SUMMARY"; return; fi
    local left=$(( LIMIT - ($(date +%s) - T0) ))
    if [ "$left" -lt "$need" ]; then echo "skip $name ($left s left)" | tee -a "$SUMMARY"; return; fi
    [ "$to" -gt $((left - 20)) ] && to=$((left - 20))
    local t=$(date +%s)
    ( cd "$tree" && timeout "$to" "${run[@]}" "$script" "$@" ) > "$OUT/$name.log" 2>&1
    local rc=$?
    [ "$rc" -eq 0 ] && touch "/tmp/ab_done/$name"
    echo "== $name ($tree) rc=$rc $(( $(date +%s) - t )) s" | tee -a "$SUMMARY"
    grep -v "^Module \|^Warp \|^   " "$OUT/$name.log" | tail -n 14 >> "$SUMMARY"
  }
  nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee -a "$SUMMARY"
  # the packed Warp must see the GPU through this driver before any step spends the lease
  if ! python -c "import warp as wp; wp.init(); assert wp.is_cuda_available(), 'no CUDA device'; \
print('warp', wp.config.version, 'on', wp.get_cuda_device().name)" 2>&1 | tail -n 3 | tee -a "$SUMMARY" \
      | grep -q "^warp .* on "; then
    echo "warp cannot use this GPU: pack another version here (bash benchmarks/gpu_ab.sh pack-warp 1.19.0)" \
      | tee -a "$SUMMARY"
    exit 1
  fi
  echo "HEAD against ${BASE[*]}" | tee -a "$SUMMARY"
  DR=(--robots 1 16 --horizons 16 --grids 0 --repeats 50)
  PL=(--horizons 8 16 --robots 1 --methods inverse_warp --precision float16)
  B4=(--horizons 8 --robots 4096 --methods inverse_warp --precision float16)
  step dreamer_head 60 300 "$R" bench_dreamer.py --out "$OUT/dreamer_head" "${DR[@]}"
  for k in 1 2; do
    step "planner_head_$k" 50 240 "$R" bench_planner.py --out "$OUT/planner_head_$k" "${PL[@]}"
    step "planner_base_$k" 50 240 "$FIRST" bench_planner.py --out "$OUT/planner_base_$k" "${PL[@]}"
    [ "$k" -eq 1 ] && step dreamer_base 60 240 "$LAST" bench_dreamer.py --out "$OUT/dreamer_base" "${DR[@]}"
  done
  GR=(--horizons 8 16 --robots 1 4096 --methods inverse_warp inverse_torch_graph inverse_torch forward_lnn_forward
      --torch-max-robots 4096)
  step grid_f16 120 300 "$R" bench_planner.py --out "$OUT/grid_f16" "${GR[@]}" --precision float16
  step grid_tf32 120 300 "$R" bench_planner.py --out "$OUT/grid_tf32" "${GR[@]}" --precision tf32
  step targets 90 240 "$R" bench_planner.py --out "$OUT/targets" --horizons 16 --robots 1 \
      --methods inverse_warp inverse_torch forward_lnn_forward --precision float16
  step trace_b1 45 120 "$R" trace_planner.py --out "$OUT/trace_b1" --robots 1 --horizon 16
  step eval_kernels 40 120 "$R" bench_eval_kernels.py --out "$OUT/eval_kernels"
  step b4096_head 60 200 "$R" bench_planner.py --out "$OUT/b4096_head" "${B4[@]}"
  step b4096_base 60 200 "$FIRST" bench_planner.py --out "$OUT/b4096_base" "${B4[@]}"
  step trace_b4096 45 150 "$R" trace_planner.py --out "$OUT/trace_b4096" --robots 4096 --horizon 8 --steps 3
  step phase_stamps 45 120 "$R" bench_dreamer.py --out "$OUT/phase_stamps" --robots 1 --horizons 16 \
      --grids 0 --repeats 20 --phase-stamps
  ( cd /tmp/wc && tar czf "$OUT/wc.tgz" --exclude='wp_dense_*' --exclude=.unpacked . ) 2> /dev/null
  echo "=== $(( $(date +%s) - T0 )) s in all; kernel cache $(du -sh "$OUT/wc.tgz" 2> /dev/null | cut -f1)" | tee -a "$SUMMARY"
  tail -n 150 "$SUMMARY"
  ;;
*)
  echo "usage: bash benchmarks/gpu_ab.sh pack-warp [VERSION] | prepare COMMIT... | aot | run" >&2
  exit 2
  ;;
esac
