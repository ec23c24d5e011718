# Bit-depth conditions: default vs this model (as restored: --refine, the depth's default tile) vs the box
# smoother, test reliefs (held-out meshes, 256² whole) and full real maps.
cd "$(dirname "$0")/../../.."  # the repository root; needs runs/release/data (python -m experiments.release) and ../shared
BITS_MODEL=${BITS_MODEL:-gdc_jax/weights/bitdepth}
for b in ${DEPTHS:-2 4 6 8 10 12}; do
  .venv/bin/python -m experiments.evaluate --dataset_dir runs/release/data --part meshes --split test \
    --checkpoint default=gdc_jax/weights/default --checkpoint bits=$BITS_MODEL --refine \
    --baselines box --notune --bits $b --closeups 2 --out_dir runs/conditions/meshes_b$b
  .venv/bin/python -m experiments.evaluate --folder ../shared/data/heightmaps \
    --checkpoint default=gdc_jax/weights/default --checkpoint bits=$BITS_MODEL --refine \
    --baselines box --notune --bits $b --closeups 2 --out_dir runs/conditions/maps_b$b
done
