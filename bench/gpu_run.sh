#!/usr/bin/env bash
# The GPU machine's runs, in phases that each fit a 10-minute device command.
# Start every device command with the DEVELOPERS.md prep line, then e.g.
#   bash bench/gpu_run.sh smoke     # GPU tests + quick benchmarks
#   bash bench/gpu_run.sh bench     # the full CUDA / GL / shadows benchmarks
# Logs and JSON go to $OUT (or ./gpu-out when run elsewhere).
set -u
# Logs and JSON are written to a scratch folder and appended, step by step, to
# one tar under $OUT (the device tool brings back at most 8 files).
dest=${OUT:-gpu-out}; mkdir -p "$dest"
out=$(mktemp -d); trap 'tar -C "$out" -rf "$dest/gpu.tar" .' EXIT
export HIVOX_JIT_CACHE=0 PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$out/gpu.txt"
step() {  # step SECONDS NAME CMD...
  local t=$1 name=$2; shift 2
  echo "=== $name"; timeout "$t" "$@" > "$out/$name.log" 2>&1; echo "rc=$?" >> "$out/$name.log"; tail -n 40 "$out/$name.log"
  tar -C "$out" -rf "$dest/gpu.tar" .
}
case "${1:-all}" in
  all)  # everything that matters in one ~9.5-minute command
    step 150 cuda_tests python -m pytest tests -m cuda -q -rs -p no:cacheprovider
    step 150 cuda_bench python bench/bench_cuda.py --json "$out/cuda.json"
    step 100 shadows python bench/bench_shadows.py --tables 2 3 --repeats 3 --no-cpu --no-embree --json "$out/shadows.json"
    step 50 gl_bench python bench/bench_gl.py --quick --json "$out/gl.json"
    # the CPU benchmark on two cores of this (quiet) host, as a stand-in for a 2-core CI machine
    NUMBA_NUM_THREADS=2 step 110 cpu_bench taskset -c 0,1 python bench/bench_cpu.py --resolutions 128 256 --repeat 7 --peer-budget 8 --json "$out/cpu.json"
    ;;
  first)  # ~8 minutes: correctness first, then the numbers that matter, on a machine never tried before
    step 120 cuda_tests python -m pytest tests -m cuda -q -rs -p no:cacheprovider
    step 110 cuda_bench python bench/bench_cuda.py --sections launch,copy,table1,hierarchy --repeat 10 --json "$out/cuda.json"
    step 70 shadows python bench/bench_shadows.py --tables 2 3 --repeats 3 --no-cpu --no-embree --json "$out/shadows.json"
    step 40 gl_bench python bench/bench_gl.py --quick --json "$out/gl.json"
    step 60 gl_tests python -m pytest tests/test_gl.py -q -rs -p no:cacheprovider
    step 60 apps_bench python bench/bench_apps.py --quick --devices cuda --json "$out/apps.json"
    ;;
  diag)  # ~6 minutes: why the GPU differs from the CPU, what the kernels cost
    step 150 diag_mismatch python bench/diag_cuda.py --sections mismatch
    step 120 diag_profile python bench/diag_cuda.py --sections profile --resolutions 128 512
    step 150 cuda_tests python -m pytest tests -m cuda -q -rs -p no:cacheprovider --durations=25 --deselect tests/test_cuda.py::test_adversarial_random_meshes_match_cpu
    ;;
  diag2)  # ~7 minutes: the FMA evidence and fix, the projections' cost, work-item sizes
    step 40 diag_ptx python bench/diag_cuda.py --sections ptx
    step 90 adversarial python -m pytest tests/test_cuda.py -v -rs -p no:cacheprovider -k "adversarial or huge or points or fma"
    step 60 diag_projections python bench/diag_cuda.py --sections projections
    step 130 diag_sweep python bench/diag_cuda.py --sections sweep,kernels
    HIVOX_CUDA_MAXREG=64 step 50 diag_sweep_r64 python bench/diag_cuda.py --sections sweep --combos none,1024x64 --cases tree128,tree1024
    HIVOX_CUDA_MAXREG=128 step 50 diag_sweep_r128 python bench/diag_cuda.py --sections sweep --combos none,1024x64 --cases tree128,tree1024
    step 90 cuda_tests_rest python -m pytest tests/test_shadows.py tests/test_tiled.py tests/test_trace.py -m cuda -v -rs -p no:cacheprovider --durations=10
    ;;
  final)  # ~3 minutes: the GPU parity tests and Table 1 after a change to the voxelizer
    step 30 diag_ptx python bench/diag_cuda.py --sections ptx
    step 110 cuda_tests python -m pytest tests/test_cuda.py -q -rs -p no:cacheprovider --durations=8 -k "adversarial or fused or paper_scenes or huge or points"
    step 80 cuda_bench python bench/bench_cuda.py --sections table1,dynamic --repeat 3 --json "$out/cuda.json"
    ;;
  once)  # ~4.5 minutes: the numbers that matter, most important first, when device time is short
    step 110 cuda_bench python bench/bench_cuda.py --sections launch,copy,table1,hierarchy --repeat 10 --json "$out/cuda.json"
    step 70 shadows python bench/bench_shadows.py --tables 2 3 --repeats 3 --no-cpu --no-embree --json "$out/shadows.json"
    step 50 cuda_tests python -m pytest tests -m cuda -v -rs -p no:cacheprovider
    step 30 gl_bench python bench/bench_gl.py --quick --json "$out/gl.json"
    ;;
  verify)  # ~8 minutes: the whole GPU test suite and the CUDA benchmark with the current schedule
    step 260 cuda_tests python -m pytest tests -m cuda -q -rs -p no:cacheprovider --durations=15
    step 230 cuda_bench python bench/bench_cuda.py --sections launch,copy,table1,hierarchy,balance,dynamic --repeat 10 --json "$out/cuda.json"
    (which ncu nsys nvdisasm; ls /usr/local/cuda*/bin | head -50) > "$out/tools.txt" 2>&1
    ;;
  apps_gl)  # ~9.5 minutes: the apps on the GPU (tests, full sizes), GL at 512^3 and 1024^3, shadows
    step 100 apps_tests python -m pytest tests/test_apps_cuda_sim.py -m cuda -q -rs -p no:cacheprovider
    step 150 apps_bench python bench/bench_apps.py --devices cuda --json "$out/apps.json"
    step 40 apps_cpu_collision python bench/bench_apps.py --devices cpu --sections collision --json "$out/apps_cpu.json"
    step 230 gl_bench_big python bench/bench_gl.py --sizes 512 1024 --variants main --repeat 3 --warmup 1 --cap 4 --e2e-repeat 0 --json "$out/gl_big.json"
    step 50 shadows python bench/bench_shadows.py --tables 2 3 --repeats 3 --no-cpu --no-embree --json "$out/shadows.json"
    ;;
  final2)  # ~5 minutes: after a schedule change, the parity tests and the benchmark it moves
    step 150 cuda_tests python -m pytest tests/test_cuda.py -q -rs -p no:cacheprovider --durations=8 -k "adversarial or fused or paper_scenes or huge or points or balance"
    step 120 cuda_bench python bench/bench_cuda.py --sections launch,table1,balance --repeat 10 --json "$out/cuda.json"
    # issue 2's CPU targets on two cores of this quiet host (a stand-in for the 2-core CI machine)
    NUMBA_NUM_THREADS=2 step 60 cpu_tree_2core taskset -c 0,1 python bench/bench_cpu.py --resolutions 256 --repeat 9 --scenes tree --no-peers --json "$out/cpu_tree_2core.json"
    NUMBA_NUM_THREADS=2 step 50 cpu_knot_2core taskset -c 0,1 python bench/bench_cpu.py --resolutions 256 --repeat 9 --scenes knot spheres --peer-methods ray --peer-budget 10 --json "$out/cpu_knot_2core.json"
    ;;
  last)  # ~9.5 minutes, for a session with one call left: new kernels' tests first, then the
        # benchmarks the open issues lack (apps at full size, GL at 512^3+, the knot's schedule, CPU)
    step 75 apps_tests python -m pytest tests/test_apps_cuda_sim.py -m cuda -q -rs -p no:cacheprovider
    step 40 cuda_tests python -m pytest tests/test_cuda.py -q -rs -p no:cacheprovider -k "paper_scenes and knot or huge"
    step 130 apps_bench python bench/bench_apps.py --devices cuda --repeat 3 --json "$out/apps.json"
    step 25 apps_cpu_collision python bench/bench_apps.py --devices cpu --sections collision --repeat 3 --json "$out/apps_cpu.json"
    step 190 gl_bench_big python bench/bench_gl.py --sizes 512 1024 --variants main --repeat 3 --warmup 1 --cap 2 --e2e-repeat 0 --json "$out/gl_big.json"
    step 60 cuda_bench python bench/bench_cuda.py --sections table1,balance --scenes knot --repeat 10 --json "$out/cuda.json"
    NUMBA_NUM_THREADS=2 step 45 cpu_tree_2core taskset -c 0,1 python bench/bench_cpu.py --resolutions 256 --repeat 5 --scenes knot tree --no-peers --json "$out/cpu_2core.json"
    ;;
  last_short)  # ~6 minutes: `last` cut down for a nearly spent budget
    step 75 apps_tests python -m pytest tests/test_apps_cuda_sim.py -m cuda -q -rs -p no:cacheprovider
    step 100 apps_bench python bench/bench_apps.py --devices cuda --repeat 3 --json "$out/apps.json"
    step 130 gl_bench_big python bench/bench_gl.py --sizes 512 1024 --variants nv,exact,raster --repeat 3 --warmup 1 --cap 2 --e2e-repeat 0 --json "$out/gl_big.json"
    step 50 cuda_bench python bench/bench_cuda.py --sections table1 --scenes knot --repeat 10 --json "$out/cuda.json"
    ;;
  micro)  # ~3 minutes: the new collision kernels on the GPU, their benchmark, the knot's schedule
    step 75 apps_tests python -m pytest tests/test_apps_cuda_sim.py -m cuda -q -rs -p no:cacheprovider
    step 45 apps_collision python bench/bench_apps.py --devices cuda,cpu --sections collision --repeat 3 --json "$out/apps_collision.json"
    step 50 cuda_bench python bench/bench_cuda.py --sections table1 --scenes knot --repeat 10 --json "$out/cuda.json"
    ;;
  smoke)
    step 240 cuda_tests python -m pytest tests -m cuda -q -rs
    step 150 gl_tests python -m pytest tests/test_gl.py -q -rs
    step 120 cuda_quick python bench/bench_cuda.py --quick --json "$out/cuda_quick.json"
    ;;
  bench)
    step 300 cuda_bench python bench/bench_cuda.py --json "$out/cuda.json"
    step 150 gl_bench python bench/bench_gl.py --json "$out/gl.json"
    step 280 shadows_bench python bench/bench_shadows.py --tables 2 3 --repeats 5 --json "$out/shadows.json"
    ;;
  s5)  # ~4 minutes: the CPU tree before/after session 5's raster change on the same 2 pinned cores
        # (the old sources travel in .old_src), that change on the GPU (parity), the tree's CUDA numbers
    NUMBA_NUM_THREADS=2 step 50 cpu_new taskset -c 0,1 python bench/bench_cpu.py --resolutions 256 --repeat 7 --scenes knot tree --no-peers --json "$out/cpu_new.json"
    NUMBA_NUM_THREADS=2 step 50 cpu_old taskset -c 0,1 python .old_src/bench/bench_cpu.py --resolutions 256 --repeat 7 --scenes knot tree --no-peers --json "$out/cpu_old.json"
    step 150 cuda_tests python -m pytest tests/test_cuda.py -m cuda -q -rs -p no:cacheprovider -k "paper_scenes or adversarial or fused or huge_triangles"
    step 110 cuda_bench python bench/bench_cuda.py --sections table1 --scenes tree --repeat 5 --json "$out/cuda_tree.json"
    ;;
  *) echo "unknown phase $1"; exit 2 ;;
esac
