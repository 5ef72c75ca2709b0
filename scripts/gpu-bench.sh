#!/usr/bin/env bash
# The benchmarks on a CUDA device: the coordinator's planning rounds (`--bench round`) and
# the paper's tables (`ntm bench`), built with the `cuda` feature by scripts/cuda-build.sh's
# toolkit (NVIDIA's PyPI wheels), and by default the same two on the CPU of the same
# machine, so that each GPU number has its baseline beside it. There is no device flag: a
# `cuda` build runs the network on the first GPU when candle can open one, else on the CPU
# without a word, so this script watches the GPU's memory during each CUDA run and fails
# when it never rose. Outputs in $OUT: device.txt, round-{cuda,cpu}.txt,
# ntm-bench-{cuda,cpu}/ (report.md, report.json, plots) with their logs, and gpu-*.csv (the
# GPU memory in use, each second of a CUDA run). Where there is no device (no nvidia-smi,
# or it lists no GPU) it says so and exits 0 having done nothing.
#
#   scripts/gpu-bench.sh                   # OUT=gpu-bench-out CPU_BASELINE=1 QUICK=0
#   QUICK=1 CPU_BASELINE=0 scripts/gpu-bench.sh   # `ntm bench --quick`, the CUDA runs only
#   NTM_BENCH_FLEETS=256,1024 scripts/gpu-bench.sh   # larger take-offs in the round bench
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v nvidia-smi >/dev/null 2>&1 || ! nvidia-smi -L 2>/dev/null | grep -q '^GPU '; then
    echo "gpu-bench: no CUDA device here (no nvidia-smi, or it lists no GPU); nothing to do"
    exit 0
fi

OUT=${OUT:-gpu-bench-out}
CPU_BASELINE=${CPU_BASELINE:-1}
QUICK=${QUICK:-0}
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"
{ nvidia-smi -L; nvidia-smi --query-gpu=name,compute_cap,driver_version,memory.total --format=csv; nvidia-smi; } \
    >"$OUT/device.txt" 2>&1
# Kernels for this GPU's architecture (cudaforge would ask nvidia-smi too; set, it is logged).
export CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-$(nvidia-smi --query-gpu=compute_cap --format=csv,noheader | head -n1 | tr -d ' .')}
# The PTX is compiled by the driver: it must be at least as new as the toolkit.
driver_cuda="$(nvidia-smi | grep -oE 'CUDA Version: [0-9]+\.[0-9]+' | head -n1 | cut -d' ' -f3)"
echo "gpu-bench: $(nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | head -n1), CUDA $driver_cuda, sm_$CUDA_COMPUTE_CAP"

# The toolkit and the environment (PATH, CUDA_HOME, LD_LIBRARY_PATH: the wheels' libraries,
# not the stub driver, so libcuda.so.1 is the installed driver's).
# shellcheck source=scripts/cuda-build.sh
source scripts/cuda-build.sh
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/ntm-cuda-target}
toolkit="$(nvcc --version | grep -oE 'release [0-9]+\.[0-9]+' | cut -d' ' -f2)"
if [ -n "$driver_cuda" ] && [ "$(printf '%s\n%s\n' "$toolkit" "$driver_cuda" | sort -V | head -n1)" != "$toolkit" ]; then
    echo "gpu-bench: the driver supports CUDA $driver_cuda, older than the toolkit's $toolkit: it cannot load the kernels" >&2
    exit 1
fi

# Runs "$@" with nvidia-smi sampling the GPU's memory in use every second into
# $OUT/gpu-$1.csv; fails when it never rose by a CUDA context's worth (candle's silent fall
# back to the CPU). Memory, not the process list: in a container nvidia-smi sees no pids.
gpu_mib() { nvidia-smi --query-gpu=memory.used --format=csv,noheader,nounits | head -n1 | tr -d ' '; }
watched() {
    local name="$1" pid sampler before peak rc=0
    shift
    before="$(gpu_mib)"
    "$@" &
    pid=$!
    (while kill -0 "$pid" 2>/dev/null; do
        echo "$(date +%s),$(gpu_mib)"
        sleep 1
    done) >"$OUT/gpu-$name.csv" &
    sampler=$!
    wait "$pid" || rc=$?
    wait "$sampler" || true
    [ "$rc" = 0 ] || return "$rc"
    peak="$(cut -d, -f2 "$OUT/gpu-$name.csv" | sort -n | tail -n1)"
    echo "gpu-bench: $name: GPU memory $before MiB before, $peak MiB at most while it ran" >&2
    if [ "$((${peak:-0} - before))" -lt 100 ]; then
        echo "gpu-bench: $name never used the GPU: candle fell back to the CPU" >&2
        return 1
    fi
}

bench_args=(bench --out)
ntm_flags=()
[ "$QUICK" = 1 ] && ntm_flags+=(--quick)

# Everything built before anything is timed.
cargo build --release --locked -p ntm-models --features cuda --bin ntm
cargo bench --locked -p ntm-coordinator --features cuda --bench round --no-run
echo "gpu-bench: round bench, cuda"
watched round-cuda cargo bench --locked -p ntm-coordinator --features cuda --bench round 2>&1 | tee "$OUT/round-cuda.txt"
echo "gpu-bench: ntm bench, cuda"
watched ntm-bench-cuda "$CARGO_TARGET_DIR/release/ntm" "${bench_args[@]}" "$OUT/ntm-bench-cuda" "${ntm_flags[@]}" 2>&1 \
    | tee "$OUT/ntm-bench-cuda.log"

if [ "$CPU_BASELINE" = 1 ]; then
    cargo build --release --locked -p ntm-models --bin ntm
    cargo bench --locked -p ntm-coordinator --bench round --no-run
    echo "gpu-bench: round bench, cpu"
    cargo bench --locked -p ntm-coordinator --bench round 2>&1 | tee "$OUT/round-cpu.txt"
    echo "gpu-bench: ntm bench, cpu"
    "$CARGO_TARGET_DIR/release/ntm" "${bench_args[@]}" "$OUT/ntm-bench-cpu" "${ntm_flags[@]}" 2>&1 \
        | tee "$OUT/ntm-bench-cpu.log"
fi
echo "gpu-bench: results in $OUT"
