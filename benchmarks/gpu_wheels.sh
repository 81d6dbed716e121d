#!/usr/bin/env bash
# Download, on a machine with PyPI, the wheels that a GPU machine without a network needs for the CUDA throughput
# benchmark, into .whl/ (ignored by git), for Python 3.12; `benchmarks/gpu_check.sh` installs them there. About
# 15 MB. They assume an image that already holds torch (a CUDA build), numpy, h5py, scikit-learn, tqdm, rich,
# typer, click, colorama, packaging, cloudpickle, imageio and typing-inspect; these are the rest of what
# sb3_bcql, its datasets and d3rlpy (the peer) import. The versions are the ones the tests run with.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .whl
platforms=()
for p in manylinux_2_28_x86_64 manylinux_2_27_x86_64 manylinux_2_17_x86_64 manylinux2014_x86_64 manylinux1_x86_64; do
    platforms+=(--platform "$p")
done
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp "${platforms[@]}" \
    -d .whl stable-baselines3==2.9.2 gymnasium==1.0.0 farama-notifications==0.0.6 minari==0.5.4 d3rlpy==2.8.1 \
    gym-notices==0.1.0 dataclasses-json==0.6.7 marshmallow==3.26.2 structlog==26.1.0 mujoco==4.1.0 \
    mujoco-core==4.1.0 glfw==2.11.1 pyopengl==4.0.0
# gym (imported by d3rlpy) is published as a source archive only: build its pure-Python wheel here
python3 -m pip wheel -q --no-deps gym==0.26.2 -w .whl
ls -l .whl
