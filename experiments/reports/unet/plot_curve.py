"""The UNet candidate's training curve so far (train loss, val PSNR, val capped mean).

  PYTHONPATH=. python experiments/reports/unet/plot_curve.py   (from the repository root)
"""

from pathlib import Path

from experiments.recipes import ablation

HERE = Path(__file__).parent

if __name__ == "__main__":
  ablation.plot_training_curves(HERE / "training_curves.png", {"unet (issue 26)": HERE})
  print("wrote", HERE / "training_curves.png")
