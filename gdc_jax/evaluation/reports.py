"""Reports of an evaluation: tables, the PSNR histogram (the paper's Fig. 7), lit close-ups.

:func:`write_report` writes per-image and average tables (Markdown and CSV),
the PSNR histogram and lit renderings (:mod:`gdc_jax.surfaces.shading`) of
close-ups where the 8-bit false contours are worst; :func:`run` scores
(gdc_jax.evaluation.scoring) and reports in one call.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import scoring
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.surfaces import shading

CLOSEUP_COLUMNS = 5  # panels per row of a close-up figure
MAX_FIGURE_WIDTH_IN = 22.0  # the PSNR figure's width for many images (its bars narrow instead)


# ----------------------------------------------------------------------------
# Tables


def format_cell(value: float, key: str) -> str:
  """A table cell: 2 decimals (3 significant digits for seconds, 1 decimal for max angles)."""
  if value is None or (isinstance(value, float) and math.isnan(value)):
    return "–"
  if math.isinf(value):
    return "inf"
  if key == "seconds":
    return f"{value:.4f}"
  return f"{value:.1f}" if key == "max_deg" else f"{value:.2f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
  """A GitHub Markdown table from a header and rows of cell strings."""
  lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
  return "\n".join(lines) + "\n"


def summary_markdown(summary: Sequence[Mapping[str, Any]],
                     labels: Mapping[str, str] | None = None) -> str:
  """Average table: rows = methods, columns PSNR / capped mean / mean / max / bad % / s."""
  labels = labels or {}
  header = ["method"] + [scoring.METRIC_TITLES[k] for k in scoring.METRIC_KEYS]
  rows = [[labels.get(r["method"], r["method"])] + [format_cell(r[k], k) for k in scoring.METRIC_KEYS]
          for r in summary]
  return markdown_table(header, rows)


def per_image_markdown(evaluation: scoring.Evaluation, labels: Mapping[str, str] | None = None) -> str:
  """The paper's Tables 1–2 layout: rows = images, columns = methods.

  Table 1: PSNR (dB), with an average PSNR and an average time row.
  Table 2: max / capped-mean normal error (degrees).
  The averages are :func:`scoring.summarize`'s (the average PSNR: the PSNR of
  the mean MSE over images).
  """
  labels = labels or {}
  cell = {(r["image"], r["method"]): r for r in evaluation.rows}
  header = ["image"] + [labels.get(m, m) for m in evaluation.methods]
  means = {row["method"]: row for row in scoring.summarize(evaluation)}
  psnr_rows = [[i] + [format_cell(cell[(i, m)]["psnr_db"], "psnr_db") for m in evaluation.methods]
               for i in evaluation.images]
  psnr_rows.append(["**Avg PSNR**"] + [format_cell(means[m]["psnr_db"], "psnr_db")
                                       for m in evaluation.methods])
  psnr_rows.append(["**Avg time (s)**"] + [format_cell(means[m]["seconds"], "seconds")
                                           for m in evaluation.methods])
  normal_rows = [[i] + [f"{cell[(i, m)]['max_deg']:.0f}/{cell[(i, m)]['capped_mean_deg']:.1f}"
                        for m in evaluation.methods] for i in evaluation.images]
  normal_rows.append(["**Avg**"] + [f"{means[m]['max_deg']:.0f}/{means[m]['capped_mean_deg']:.1f}"
                                    for m in evaluation.methods])
  return ("PSNR of each method (dB; Table 1 layout)\n\n" + markdown_table(header, psnr_rows)
          + "\nNormal errors of each method, maximum/capped mean (degrees; Table 2 layout)\n\n"
          + markdown_table(header, normal_rows))


# ----------------------------------------------------------------------------
# Figures


def pyplot():
  """matplotlib.pyplot on the non-interactive Agg backend, imported on first use (start-up time)."""
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  return plt


def plot_psnr_histogram(path: str | os.PathLike, evaluation: scoring.Evaluation,
                        labels: Mapping[str, str] | None = None, title: str = "") -> None:
  """The paper's Fig. 7, PSNR of each method on each test image (grouped bars, a legend),
  above each method's spread over the images: one row per method, a dot per image, a bar at
  its average (summarize's: the PSNR of the mean MSE), the 8-bit input's average dashed.

  One colour per method in both panels (tab10, then tab20 beyond 10 methods).
  """
  plt = pyplot()
  labels = labels or {}
  cell = {(r["image"], r["method"]): r["psnr_db"] for r in evaluation.rows}
  methods = list(evaluation.methods)
  names = [labels.get(m, m) for m in methods]
  n_img, n_met = len(evaluation.images), len(methods)
  values = np.array([[cell[(i, m)] for i in evaluation.images] for m in methods], np.float64)
  finite = values[np.isfinite(values)]
  lo = float(finite.min()) - 1.0 if finite.size else 0.0
  hi = float(finite.max()) + 1.0 if finite.size else 1.0
  average = {row["method"]: row["psnr_db"] for row in scoring.summarize(evaluation)}
  colors = plt.get_cmap("tab10" if n_met <= 10 else "tab20").colors
  width_in = min(MAX_FIGURE_WIDTH_IN, max(9.0, 0.16 * n_img * max(n_met, 2) + 4.0))
  fig, (ax_bar, ax_dots) = plt.subplots(
      2, 1, figsize=(width_in, 4.0 + 0.32 * n_met), height_ratios=(1.0, 0.35 + 0.07 * n_met))
  bar_w = 0.8 / n_met
  x = np.arange(n_img)
  for k, (name, color) in enumerate(zip(names, colors)):
    ax_bar.bar(x + (k - (n_met - 1) / 2) * bar_w, np.clip(values[k], lo, hi) - lo, bar_w,
               bottom=lo, label=name, color=color)
  ax_bar.set_xticks(x)
  ax_bar.set_xticklabels([str(k + 1) for k in range(n_img)])
  ax_bar.set_xlim(-0.5, n_img - 0.5)
  ax_bar.set_xlabel("test image")
  ax_bar.set_ylabel("PSNR (dB)")
  ax_bar.set_ylim(lo, hi)
  ax_bar.set_title(title or "PSNR over the test set of each method", fontsize=10)
  ax_bar.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="method",
                title_fontsize=8)
  rows = np.arange(n_met)[::-1]  # the first method on top, as in the tables
  for k, (method, color) in enumerate(zip(methods, colors)):
    ax_dots.scatter(np.clip(values[k], lo, hi), np.full(n_img, rows[k]), s=18, color=color,
                    alpha=0.8, zorder=3)
    if average.get(method) is not None:
      ax_dots.plot([average[method]] * 2, [rows[k] - 0.32, rows[k] + 0.32], color="k",
                   linewidth=2.0, zorder=4)
  if average.get(scoring.INPUT_METHOD) is not None:
    ax_dots.axvline(average[scoring.INPUT_METHOD], color="0.4", linestyle="--", linewidth=1)
  ax_dots.set_yticks(rows)
  ax_dots.set_yticklabels(names, fontsize=8)
  ax_dots.set_ylim(-0.6, n_met - 0.4)
  ax_dots.set_xlim(lo, hi)
  ax_dots.grid(axis="x", color="0.9")
  ax_dots.set_xlabel("PSNR (dB): a dot per test image, a bar at the method's average; "
                     "dashed: the 8-bit input's average", fontsize=9)
  fig.tight_layout()
  formats.write_figure(path, fig)
  plt.close(fig)


def render_closeup(path: str | os.PathLike, closeup: Mapping[str, Any], image_name: str,
                   labels: Mapping[str, str] | None = None, row_metrics=None) -> None:
  """Lit renderings (gdc_jax.surfaces.shading) of one close-up: truth, then each method."""
  plt = pyplot()
  labels = labels or {}
  panels = [("truth", closeup["truth"])] + list(closeup["methods"].items())
  ncols = min(len(panels), CLOSEUP_COLUMNS)
  nrows = -(-len(panels) // ncols)
  fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 3.2 * nrows), squeeze=False)
  for ax in axes.flat[len(panels):]:
    ax.set_axis_off()
  for ax, (name, height) in zip(axes.flat, panels):
    lit = shading.to_uint8(shading.shade(height, mask=closeup["mask"]))
    ax.imshow(lit, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    title = labels.get(name, name)
    if row_metrics and name in row_metrics:
      row = row_metrics[name]
      title += f"\n{row['psnr_db']:.2f} dB, {row['capped_mean_deg']:.1f}°"
    ax.set_title(title, fontsize=8)
    ax.set_axis_off()
  top, left = closeup["origin"]
  side = closeup["truth"].shape[0]
  fig.suptitle(f"{image_name}: close-up {side}×{closeup['truth'].shape[1]} px at (row {top}, "
               f"col {left}), lit at {shading.DEFAULT_ELEVATION_DEG:.0f}° elevation; "
               "PSNR / capped-mean error of the whole image", fontsize=9)
  fig.tight_layout()
  formats.write_figure(path, fig)
  plt.close(fig)



# ----------------------------------------------------------------------------
# Report


def write_report(evaluation: scoring.Evaluation, out_dir: str | os.PathLike,
                 labels: Mapping[str, str] | None = None, title: str = "",
                 methods_info: Mapping[str, Any] | None = None) -> dict[str, Any]:
  """Writes the tables and figures of one evaluation under `out_dir`.

  Files: summary.md / summary.csv (averages), per_image.md (Tables 1–2
  layout) / per_image.csv (one row per image and method), psnr_histogram.png
  (Fig. 7), closeups/<image>.png (lit renderings), methods.json.

  Returns {"summary": rows, "files": [paths]}.
  """
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  summary = scoring.summarize(evaluation)
  files = []

  def put(name, writer, *args, **kwargs):
    path = out_dir / name
    writer(path, *args, **kwargs)
    files.append(path)

  put("summary.csv", formats.write_csv, summary, ["method", "images", *scoring.METRIC_KEYS])
  put("per_image.csv", formats.write_csv, evaluation.rows, ["image", "method", *scoring.METRIC_KEYS])
  heading = f"# {title}\n\n" if title else ""
  put("summary.md", formats.write_text,
      heading + f"Averages over {len(evaluation.images)} test images.\n\n"
      + summary_markdown(summary, labels))
  put("per_image.md", formats.write_text, heading + per_image_markdown(evaluation, labels))
  put("psnr_histogram.png", plot_psnr_histogram, evaluation, labels=labels, title=title)
  if methods_info is not None:
    put("methods.json", formats.write_json, dict(methods_info))
  cell = {(r["image"], r["method"]): r for r in evaluation.rows}
  if evaluation.closeups:
    (out_dir / "closeups").mkdir(exist_ok=True)
  for image_name, closeup in evaluation.closeups.items():
    row_metrics = {m: cell[(image_name, m)] for m in evaluation.methods}
    put(f"closeups/{scoring.safe_name(image_name)}.png", render_closeup, closeup, image_name,
        labels=labels, row_metrics=row_metrics)
  return {"summary": summary, "files": files}


def run(images: Sequence[datasets.TestImage], methods: Sequence[comparators.Method], out_dir: str | os.PathLike,
        num_closeups: int = 4, closeup_px: int = 96, labels: Mapping[str, str] | None = None,
        title: str = "", progress: bool = False) -> dict[str, Any]:
  """:func:`evaluate` then :func:`write_report`; returns the report dict plus 'evaluation'."""
  evaluation = scoring.evaluate(images, methods, num_closeups=num_closeups, closeup_px=closeup_px,
                        progress=progress)
  info = {m.name: dict(m.info) for m in methods}
  report = write_report(evaluation, out_dir, labels=labels, title=title, methods_info=info)
  report["evaluation"] = evaluation
  return report
