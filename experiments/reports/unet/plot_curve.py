"""The UNet candidate's training curves (train loss, val PSNR, val capped mean): both runs.

  PYTHONPATH=. python experiments/reports/unet/plot_curve.py   (from the repository root)
"""

from pathlib import Path

from experiments.recipes import ablation

HERE = Path(__file__).parent

if __name__ == "__main__":
  ablation.plot_training_curves(HERE / "training_curves.png", {
      "2026-12-22: gradient loss to step 6000": HERE,
      "2026-12-18: gradient loss to step 1000": HERE / "run_2026_12_18"})
  print("wrote", HERE / "training_curves.png")
