"""Val PSNR / capped mean of a model on the run's validation crops (as the training logs them)."""
import sys
import numpy as np
from gdc_jax.core import metrics
from gdc_jax.files import datasets
from gdc_jax.restoration import registry, inference

images = datasets.load_split("runs/unet/data", "val", 256, "center", None)
model = registry.load_model(sys.argv[1])
rows = []
for im in images:
  out = inference.tiled_restore(im.gray, model.params, model.config)
  e = metrics.normal_errors(out, im.truth, im.mask)
  rows.append((metrics.psnr(out, im.truth, im.mask), e["capped_mean_deg"],
               metrics.psnr(im.gray, im.truth, im.mask)))
rows = np.array(rows)
print(sys.argv[1], len(images), "psnr", rows[:, 0].mean(), "gain", (rows[:, 0] - rows[:, 2]).mean(),
      "capped", rows[:, 1].mean())
