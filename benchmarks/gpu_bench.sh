#!/usr/bin/env bash
# jaxgran on a GPU: batched paper-720 systems and wide cells, against the
# single-rank LAMMPS CPU throughput measured on the project's CPU machine.
#
#   bash benchmarks/gpu_bench.sh [LAMMPS_REF]      # one short command (aimed at < 5 min)
#
# LAMMPS_REF: single-rank LAMMPS particle-steps/s on paper-720, the yardstick
# of docs/performance.md (the disks deck with the OPENMP styles, measured
# with benchmarks/compare_lammps.py on the 2-core CPU machine). Prints the
# card, then two JSON objects (the format of compare_lammps.py --json):
# float32 batches B = 1, 16, 256, 1024, 4096 and two wide cells, and a
# float64 row (B = 1 and 256). Their ratios compare each jaxgran case with
# LAMMPS_REF. Needs jaxgran installed with a CUDA jaxlib (pip install -e .
# and jax[cuda12] of the pinned jax version); it does not run LAMMPS. It has
# not been run on a GPU yet (docs/performance.md, section 8).
set -euo pipefail
cd "$(dirname "$0")/.."
REF="${1:-1.291e7}"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
python3 -c "import jaxgran, jax; print('jax devices:', jax.devices())"
python3 benchmarks/compare_lammps.py --json --ranks "" --lammps-ref "$REF" \
    --reps 2 --steps 2000 --batches 1,16,256,1024,4096 --wide 16,128
python3 benchmarks/compare_lammps.py --json --ranks "" --lammps-ref "$REF" \
    --reps 2 --steps 1000 --batches 1,256 --wide "" --dtype float64
