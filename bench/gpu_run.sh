#!/usr/bin/env bash
# The GPU machine's runs, in phases that each fit a 10-minute device command.
# Start every device command with the DEVELOPERS.md prep line, then
#   bash bench/gpu_run.sh smoke     # ~2 min: a new machine works (GPU, tools, parity on 2 scenes)
#   bash bench/gpu_run.sh tests     # ~5 min: every `-m cuda` test and the PTX lint (send it alone)
#   bash bench/gpu_run.sh bench     # ~9 min: the CUDA benchmark against cuda_voxelizer (.peers)
#   bash bench/gpu_run.sh sweep     # ~4 min: the pipeline's tunables swept; with .old_src/, the
#                                   #   previous version beside this one (CUDA, and the CPU on 2 cores)
#   bash bench/gpu_run.sh raster    # ~1 min: the visibility raster alone, per register cap
#   bash bench/gpu_run.sh shadows   # ~5 min: soft shadows, Tables 2 and 3, the fixed cost, 1024^3
#   bash bench/gpu_run.sh quick     # ~9 min: parity on two scenes, shadows, the peer (one call)
#   bash bench/gpu_run.sh regress   # ~7 min: the shadow pass against .old_src/'s, and its schedules
#   bash bench/gpu_run.sh shadow_sweep  # ~5 min: the rays kernel's register cap (0, 64, 72, 80)
#   bash bench/gpu_run.sh spread    # ~4 min: the voxelizer's triangle order (config.cuda_spread)
#   bash bench/gpu_run.sh profile   # ~4 min: Nsight Compute on the voxelizer
#   bash bench/gpu_run.sh dynamic   # ~7 min: dynamic scenes (bench_dynamic) and a dataset on
#                                   #   one GPU worker (bench_batch)
#   bash bench/gpu_run.sh profile_shadows  # ~5 min: the shadow kernels' resources and Nsight Compute,
#                                   #   beside .old_src/'s
# Several phases run in order: `bash bench/gpu_run.sh smoke shadows`.
# Each step's log is appended to one $OUT/gpu.tar as soon as it ends (the device tool brings
# back at most 8 files); the old sources, when carried in .old_src/, are timed beside the new.
set -u
dest=${OUT:-gpu-out}; mkdir -p "$dest"
out=$(mktemp -d); trap 'tar -C "$out" -rf "$dest/gpu.tar" .' EXIT
export HIVOX_JIT_CACHE=0 PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
step() {  # step SECONDS NAME CMD...
  local t=$1 name=$2; shift 2
  echo "=== $name"; timeout "$t" "$@" > "$out/$name.log" 2>&1; echo "rc=$?" >> "$out/$name.log"
  tail -n 30 "$out/$name.log"
  tar -C "$out" -rf "$dest/gpu.tar" .
}
peer=()
[ -x .peers/cuda_voxelizer ] && peer=(--peer-exe .peers/cuda_voxelizer)
phase() {
case "$1" in
  smoke)
    step 200 lint python -m hivox.backends.cuda.lint
    step 150 parity python -m pytest tests/test_cuda.py tests/test_trace_cuda.py -q -rs \
      -p no:cacheprovider -m cuda -k "paper_scenes and (spheres or knot) or fused or huge or \
      back_edge or renderer_passes or queries_match"
    ;;
  tests)
    # the lint beside the tests, and the tests in 8 processes where pytest-xdist is found
    # (compiling is most of their time; the GPU machine has it)
    timeout 200 python -m hivox.backends.cuda.lint > "$out/lint.log" 2>&1 &
    par=(); python -c "import xdist" 2>/dev/null && par=(-n 8)
    step 420 cuda_tests python -m pytest tests -m cuda -q -rs -p no:cacheprovider "${par[@]}" \
      --durations=15
    wait; tail -n 3 "$out/lint.log"
    ;;
  bench)
    step 170 cuda_bench python bench/bench_cuda.py --sections launch,copy,table1,huge,hierarchy \
      --repeat 10 --json "$out/cuda.json"
    # the peer to 1024^3 (its 2048^3 runs print no time within minutes: its managed grid;
    # each of its processes reads the tree's 607,608 triangles first, so 240 s ended at 1024^3)
    [ ${#peer[@]} -gt 0 ] && step 330 peer python bench/bench_cuda.py --sections table1,peer \
      --methods conservative --sizes 128 256 512 1024 --repeat 5 --peer-repeat 2 "${peer[@]}" \
      --json "$out/peer.json"
    ;;
  sweep)
    # occupancy (the pipeline is latency-bound at 8 warps per SM: 201 registers and
    # 34 KiB of shared memory per 64-thread block) against spills
    for cfg in "HIVOX_CUDA_MAXREG=0" "HIVOX_CUDA_MAXREG=128" "HIVOX_CUDA_VOX_BLOCK=32" \
               "HIVOX_CUDA_VOX_BLOCK=32 HIVOX_CUDA_MAXREG=128"; do
      name=$(echo "$cfg" | tr ' =' '_-')
      env $cfg timeout 75 python bench/bench_cuda.py --sections table1 --scenes knot,tree \
        --methods conservative,paper --sizes 128 1024 2048 --repeat 5 --label "$cfg" \
        --json "$out/sweep_$name.json" > "$out/sweep_$name.log" 2>&1
      tail -n 14 "$out/sweep_$name.log"
      tar -C "$out" -rf "$dest/gpu.tar" .
    done
    if [ -d .old_src ]; then   # the previous version's CUDA voxelizer, same card, same run
      step 90 cuda_old python .old_src/bench/bench_cuda.py --sections table1 --scenes knot,tree \
        --repeat 5 --json "$out/cuda_old.json"
    fi
    if [ -d .old_src ]; then   # the CPU before and after, on the same two pinned cores
      NUMBA_NUM_THREADS=2 step 60 cpu_new taskset -c 0,1 python bench/bench_cpu.py \
        --resolutions 256 --repeat 5 --scenes knot tree --no-peers --json "$out/cpu_new.json"
      NUMBA_NUM_THREADS=2 step 60 cpu_old taskset -c 0,1 python .old_src/bench/bench_cpu.py \
        --resolutions 256 --repeat 5 --scenes knot tree --no-peers --json "$out/cpu_old.json"
    fi
    ;;
  spread)   # the order of the triangles (config.cuda_spread), one process per value
    for sp in 1 4 8 16; do
      HIVOX_CUDA_SPREAD=$sp step 100 "spread_$sp" python bench/bench_cuda.py --sections table1 \
        --scenes knot,tree --methods conservative,paper --sizes 128 256 1024 2048 --repeat 5 \
        --label "HIVOX_CUDA_SPREAD=$sp" --json "$out/spread_$sp.json"
    done
    ;;
  profile)
    for scene in "tree 1024 conservative" "tree 128 conservative" "tree 1024 paper"; do
      set -- $scene
      step 90 "ncu_$1_$2_$3" ncu --target-processes all -k regex:voxelize_pipeline --launch-skip 3 \
        --launch-count 1 --section SpeedOfLight --section Occupancy --section LaunchStats \
        --section WarpStateStats --section MemoryWorkloadAnalysis --section SchedulerStats \
        python bench/profile_voxelize.py $scene 4
    done
    ;;
  quick)   # one call's worth of the three: parity on two scenes, shadows, the peer
    step 110 parity python -m pytest tests/test_cuda.py -q -rs -p no:cacheprovider -m cuda \
      -k "paper_scenes and (spheres or knot) or fused or huge"
    step 240 shadows python bench/bench_shadows.py --tables fixed 2 big 3 --repeats 3 --no-cpu \
      --no-embree --json "$out/shadows.json"
    [ ${#peer[@]} -gt 0 ] && step 200 peer python bench/bench_cuda.py --sections table1,peer \
      --methods conservative --repeat 5 --peer-repeat 2 "${peer[@]}" --json "$out/peer.json"
    ;;
  dynamic)  # frames of a deformed knot (the API and GPU-resident), and a dataset on one GPU worker
    step 200 dynamic python bench/bench_dynamic.py --json "$out/dynamic.json"
    step 240 batch_gpu python bench/bench_batch.py --gpus 1 --workers 1 8 16 -r 256 \
      --json "$out/batch_gpu.json"
    ;;
  raster)   # the visibility raster alone, per register cap of its face kernel; with
            # .old_src/raster_faces.py (another _raster_faces_k), that kernel beside
    base=(); [ -f .old_src/raster_faces.py ] && base=(--baseline .old_src/raster_faces.py)
    step 200 raster python bench/bench_raster.py --max-registers 0 64 72 80 96 "${base[@]}" \
      --json "$out/raster.json"
    ;;
  shadows)
    step 330 shadows python bench/bench_shadows.py --tables fixed 2 3 big --repeats 5 --no-cpu \
      --no-embree --json "$out/shadows.json"
    ;;
  regress)  # the shadow pass against an older version's, same card, same call; .old_src/ holds
            # that version's bench/ and src/ (git archive OLD bench src | tar -x -C .old_src)
    common=(--tables 2 3 --spp 1 512 --res 32 128 --scenes knot --no-cpu --no-embree --repeats 3)
    if [ -d .old_src ]; then
      step 150 shadows_old env PYTHONPATH=/tmp/site:$PWD/.old_src/src python .old_src/bench/bench_shadows.py \
        "${common[@]}" --method conservative
    fi
    step 100 shadows_conservative python bench/bench_shadows.py "${common[@]}" --method conservative
    step 100 shadows_pixel python bench/bench_shadows.py "${common[@]}" --mapping pixel
    HIVOX_TRACE_MAXREG=128 step 100 shadows_maxreg128 python bench/bench_shadows.py "${common[@]}"
    ;;
  shadow_sweep)   # the rays kernel's register cap (occupancy against spills), knot and tree at
                  # 128^3, one process per cap; the CPU kernels compiled once (a cache for this phase)
    for r in 0 64 72 80; do
      HIVOX_JIT_CACHE=1 HIVOX_CACHE_DIR=/tmp/hivox-jit-sweep step 90 "shadow_maxreg_$r" python \
        bench/bench_shadows.py --tables 2 big --spp 1 128 --scenes knot tree --no-cpu --no-embree \
        --no-flat --repeats 3 --max-registers "$r" --json "$out/shadow_maxreg_$r.json"
    done
    rm -rf /tmp/hivox-jit-sweep
    ;;
  profile_shadows)  # the ray kernels' resources and one Nsight Compute frame, knot 128^3, 1 spp;
                    # with .old_src/ (holding a copy of bench/profile_shadows.py), the older tree's too
    secs=(--section SpeedOfLight --section Occupancy --section LaunchStats --section WarpStateStats
          --section MemoryWorkloadAnalysis_Tables --section SchedulerStats --section ComputeWorkloadAnalysis)
    for tv in ${SHADOW_TRAVERSALS:-flat}; do
      step 120 "ncu_shadow_$tv" ncu --target-processes all -k 'regex:rays' --launch-skip 2 \
        --launch-count 1 "${secs[@]}" python bench/profile_shadows.py knot 128 $tv 1
      [ -d .old_src ] && step 120 "ncu_shadow_old_$tv" env PYTHONPATH=/tmp/site ncu \
        --target-processes all -k 'regex:rays' --launch-skip 2 --launch-count 1 \
        "${secs[@]}" python .old_src/bench/profile_shadows.py knot 128 $tv 1
    done
    # the query kernel on the frame's own segments: active threads per warp instruction
    step 120 ncu_occluded ncu --target-processes all -k regex:occluded --launch-skip 2 \
      --launch-count 1 --metrics smsp__thread_inst_executed_per_inst_executed.ratio,\
smsp__inst_executed.sum,gpu__time_duration.sum,launch__registers_per_thread \
      python bench/profile_shadows.py knot 128 flat 1 5 conservative queries
    ;;
  *) echo "unknown phase $1 (smoke, tests, bench, sweep, spread, raster, shadows, shadow_sweep, quick,"\
          "regress, profile, profile_shadows, dynamic)"; exit 2 ;;
esac
}
for p in "${@:-smoke}"; do phase "$p"; done
