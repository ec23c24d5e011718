"""The deeper UNet's training curves (train loss, val PSNR, val capped mean), beside the UNet it grew from.

  PYTHONPATH=. python experiments/reports/unet_deep/plot_curve.py   (from the repository root)

Each run on its own step axis: this run's step 0 is the previous UNet's step 5750.
"""

from pathlib import Path

from experiments.recipes import ablation

HERE = Path(__file__).parent

if __name__ == "__main__":
  runs = {"deeper UNet, grown (2026-12-22)": HERE}
  if (HERE / "stage2" / "metrics.jsonl").is_file():
    runs["deeper UNet, stage 2: normal loss"] = HERE / "stage2"
  runs["previous UNet (2026-12-22)"] = HERE.parent / "unet"
  ablation.plot_training_curves(HERE / "training_curves.png", runs)
  print("wrote", HERE / "training_curves.png")
