#!/usr/bin/env bash
# Builds the coordinator with the `cuda` feature (candle's CUDA device) on any Linux host
# with the Rust toolchain, Python 3 and a C/C++ compiler: no GPU, no driver and no CUDA
# install needed. The CUDA toolkit comes from NVIDIA's PyPI wheels (CUDA 13 wheels all
# unpack into one tree, site-packages/nvidia/cu13, with bin/nvcc, include/ and lib/), in a
# venv kept for the next run. What that tree lacks for the link is made beside it, in
# $VENV/cuda-root: the unversioned lib*.so names the linker asks for, and a stub
# libcuda.so (the driver API comes with the driver, never with a wheel; cudarc links it
# because candle asks for its `dynamic-linking`). Ends with `coordinator --help` run
# against the stub, which catches a binary that cannot load its libraries.
#
#   scripts/cuda-build.sh                      # CARGO_TARGET_DIR=~/.cache/ntm-cuda-target
#   CUDA_COMPUTE_CAP=90 scripts/cuda-build.sh  # kernels for sm_90 (H100/H200); default 80
#   source scripts/cuda-build.sh               # only the environment (PATH, CUDA_HOME,
#                                              # LD_LIBRARY_PATH, ...), for scripts/gpu-bench.sh;
#                                              # it also cds to the root and sets -euo pipefail
#
# The binary needs libcuda.so.1 from a driver, and the wheels' libraries at run time:
# LD_LIBRARY_PATH="$CUDA_HOME/lib64" (never lib64/stubs where a driver is installed).
# The kernels are PTX, compiled by the driver on first use: a driver older than the
# toolkit (CUDA 13.0 here, driver 580 or newer) refuses them.
set -euo pipefail

# CUDA 13.0, the versions NVIDIA's own `cuda-toolkit==13.0.2` metapackage pins (cudarc
# 0.19.10 reads the version from `nvcc --version`: 13.0 is its feature cuda-13000).
CUDA_WHEELS=(
    nvidia-cuda-nvcc==13.0.88     # nvcc, ptxas, fatbinary, nvlink, cudafe++
    nvidia-cuda-crt==13.0.88      # nvcc's crt/ headers
    nvidia-nvvm==13.0.88          # cicc, libdevice
    nvidia-cuda-cccl==13.0.85     # <nv/target>, which cuda_fp16.h/cuda_bf16.h include
    nvidia-cuda-runtime==13.0.96  # cuda_runtime.h, cuda.h, cuda_fp16.h, libcudart.so.13
    nvidia-cuda-nvrtc==13.0.88    # libnvrtc.so.13 (cudarc's nvrtc feature)
    nvidia-cublas==13.1.0.3       # libcublas.so.13, libcublasLt.so.13
    nvidia-curand==10.4.0.35      # libcurand.so.10
)
VENV=${CUDA_VENV:-$HOME/.cache/ntm-cuda-venv}
export CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-80}

cuda_env() {
    [ -x "$VENV/bin/pip" ] || python3 -m venv "$VENV"
    # A no-op (and offline) once the pinned versions are there.
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "${CUDA_WHEELS[@]}"
    local site cu root lib f base
    site="$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    cu="$site/nvidia/cu13"
    [ -x "$cu/bin/nvcc" ] || { echo "cuda-build: no nvcc in $cu" >&2; return 1; }

    # The root the build scripts are given: cudaforge (candle-kernels) takes the first nvcc
    # on PATH, cudarc searches $CUDA_HOME/lib64 and lib64/stubs. nvcc finds its headers and
    # cicc through nvcc.profile, relative to its own (real) directory in the wheel tree.
    root="$VENV/cuda-root"
    lib="$root/lib64"
    rm -rf "$root"
    mkdir -p "$lib/stubs"
    ln -s "$cu/bin" "$root/bin"
    ln -s "$cu/include" "$root/include"
    ln -s "$cu/nvvm" "$root/nvvm"
    for f in "$cu"/lib/lib*.so.*; do
        base="$(basename "$f")"
        ln -s "$f" "$lib/$base"
        ln -sfn "$base" "$lib/${base%%.so.*}.so" # libcublas.so -> libcublas.so.13
    done

    # The stub driver: every cu* function that cudarc's driver bindings declare, each
    # returning CUDA_ERROR_STUB_LIBRARY (34), as NVIDIA's own stub does; soname
    # libcuda.so.1, the driver's, so the binary asks for the real one at run time.
    local cudarc_ver sys
    cudarc_ver="$(awk '/^name = "cudarc"$/ { getline; gsub(/"/, "", $3); print $3 }' Cargo.lock)"
    cargo fetch --locked --quiet
    sys="$(ls "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/"cudarc-$cudarc_ver"/src/driver/sys/mod.rs | head -n1)"
    grep -oE '^pub unsafe fn cu[A-Za-z0-9_]+' "$sys" | awk '{ print "int " $4 "(void) { return 34; }" }' \
        | sort -u >"$lib/stubs/libcuda.c"
    cc -shared -fPIC -O1 -Wl,-soname,libcuda.so.1 -o "$lib/stubs/libcuda.so" "$lib/stubs/libcuda.c"
    ln -s libcuda.so "$lib/stubs/libcuda.so.1"

    export CUDA_HOME="$root"
    export PATH="$root/bin:$PATH"
    export LD_LIBRARY_PATH="$lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
    # candle-kernels compiles on as many threads as there are cores: each nvcc takes ~1 GiB.
    export CUDAFORGE_THREADS=${CUDAFORGE_THREADS:-$(nproc)}
}

cd "$(dirname "${BASH_SOURCE[0]}")/.."
cuda_env
if [ "${BASH_SOURCE[0]}" != "$0" ]; then
    return 0 # sourced: the environment only
fi

export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/ntm-cuda-target}
nvcc --version | tail -n 2
cargo build --release --locked -p ntm-coordinator --features cuda --bin coordinator
BIN="$CARGO_TARGET_DIR/release/coordinator"

# The smoke check, against the stub driver when there is no real one.
missing="$(LD_LIBRARY_PATH="$LD_LIBRARY_PATH:$CUDA_HOME/lib64/stubs" ldd "$BIN" | grep 'not found' || true)"
[ -z "$missing" ] || { echo "cuda-build: $BIN cannot load: $missing" >&2; exit 1; }
LD_LIBRARY_PATH="$LD_LIBRARY_PATH:$CUDA_HOME/lib64/stubs" "$BIN" --help >/dev/null
echo "built $BIN (cuda, sm_$CUDA_COMPUTE_CAP): $(ldd "$BIN" 2>/dev/null | grep -oE 'lib(cuda|cudart|cublas|cublasLt|curand|nvrtc)\.so\.[0-9]+' | sort -u | tr '\n' ' ')"
