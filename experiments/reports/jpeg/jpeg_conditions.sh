# JPEG conditions: 128² crops, NL-means/BM3D tuned on JPEG'd val crops of the same part;
# the models' outputs projected onto the table of quality q (experiments.evaluate --jpeg_projection).
cd "$(dirname "$0")/../../.."  # the repository root; needs runs/release/data (python -m experiments.release) and ../shared
for q in ${QUALITIES:-95 85 75}; do
  .venv/bin/python -m experiments.evaluate --dataset_dir runs/release/data --part meshes --split test --crop 128 \
    --checkpoint default=gdc_jax/weights/default --checkpoint jpeg=gdc_jax/weights/jpeg \
    --baselines nlm,bm3d --tune_max_images 4 --jpeg_quality $q --closeups 2 --out_dir runs/conditions/meshes_q$q
  .venv/bin/python -m experiments.evaluate --folder ../shared/data/heightmaps --crop 128 --part heights \
    --tune_dataset runs/release/data \
    --checkpoint default=gdc_jax/weights/default --checkpoint jpeg=gdc_jax/weights/jpeg \
    --baselines nlm,bm3d --tune_max_images 4 --jpeg_quality $q --closeups 2 --out_dir runs/conditions/maps_q$q
done
