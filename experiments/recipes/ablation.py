"""The loss ablation of the paper (its Tables 1–2): its four losses, or any registered, one config.

For each loss of ``config.losses`` GDCNet is trained under the same config
(:func:`gdc_jax.training.train.train_and_evaluate`), with the paper's choice of output:

    normal (Eq. 4)                  Φ = 0.5·tanh(·), bounded to [−0.5, 0.5]
    height (Eq. 5, "L1"), Laplacian (Eq. 6, "L2"), gradient (Eq. 7, "L3")
                                    Φ unbounded ("free of rounding error constraints")

(``config.bound_all = True`` bounds all four). ``config.losses`` may name
any loss spec of :mod:`gdc_jax.core.losses` beside the paper's four (LOSSES):
a loss registered in ``losses.LOSSES`` by the process that runs the
ablation, or a weighted sum such as ``normal+0.01*laplacian``
(:func:`check_losses`); those train unbounded unless bound_all.

Every trained model and the classical baselines are then evaluated with
:mod:`gdc_jax.evaluation`, either (``config.ablation.release_test_sets``) on
the release's test sets, one per part of a combined dataset with the baselines of
``config.release.baselines`` tuned on the val split of that part
(experiments.recipes.release.evaluate_methods; reports in eval/<part>/), or with the
baselines of ``config.ablation.baselines`` (tuned once on the validation
split of the dataset, never on test images) on

  * the in-domain test set: the dataset's ``test`` split (held-out meshes),
    or ``val`` when the dataset has no test split, and
  * the out-of-domain set: a folder of real height maps
    (``config.ablation.ood_dir``, '' for none), each mapped to [0, 255] and cropped.

The dataset is ``config.dataset_dir``; experiments.ablate_losses makes one
with data_gen when the config leaves it empty, and resolves ood_dir 'auto'.

Workdir layout (:func:`run_ablation`):
  runs/<loss>/            one training workdir per loss (resumable; best_model/ inside;
                          run_name: a spec's '+' and '*' written as '_')
  tuned_params.json       the baselines' parameters tuned on the val split
  eval_<set>/             gdc_jax.evaluation outputs per test set (tables, Fig. 7, close-ups)
  training_curves.png     train loss, val PSNR and val normal error against steps
  report.md               the tables of all test sets, as the paper's Tables 1–2
  ablation.csv            one row per (test set, method): PSNR, normal errors, seconds
  training.csv            one row per loss: bounded, steps, best step, val metrics, seconds
  results.json            all of the above as data
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import ml_collections
import numpy as np

from gdc_jax.core import losses as losses_lib
from gdc_jax.core import models
from gdc_jax.evaluation import baselines
from gdc_jax.evaluation import comparators
from gdc_jax.evaluation import reports
from gdc_jax.evaluation import scoring
from gdc_jax.evaluation import testsets
from gdc_jax.files import datasets
from gdc_jax.files import formats
from gdc_jax.training import train

LOSSES = ("height", "laplacian", "gradient", "normal")
# The paper's names for the loss columns of Table 1 and their equations.
LOSS_LABELS = {
    "height": "L1 height (Eq. 5)",
    "laplacian": "L2 Laplacian (Eq. 6)",
    "gradient": "L3 gradient (Eq. 7)",
    "normal": "normal (Eq. 4, GDCNet)",
}
# The paper's averages over its 32 test maps (Table 1 and Sec. 4): PSNR dB, mean normal error °.
PAPER_PSNR_DB = {"height": 67.65, "laplacian": 58.43, "gradient": 66.13, "normal": 68.96}
PAPER_MEAN_NORMAL_DEG = {"height": 3.253, "laplacian": 4.961, "gradient": 3.362, "normal": 2.728}
OOD_AUTO = "auto"  # config.ablation.ood_dir: a main's default folder, if it exists
# The larger run the report points at, and what it found (a CPU budget; see the study).
LARGER_RUN = ("experiments/configs/ablation_release.py (800 steps per loss from scratch on the "
              "release's data, about 1 h on 2 CPU cores)")
LARGER_RUN_STUDY = "experiments/studies/loss_ablation_2026_12_14.md"


def resolve_ood_dir(setting: str) -> Path | None:
  """The out-of-domain folder of config.ablation.ood_dir ('' → none); it must exist."""
  if not setting:
    return None
  if setting == OOD_AUTO:
    raise ValueError("config.ablation.ood_dir = 'auto' is resolved by experiments.ablate_losses; "
                     "give the library a folder or ''")
  path = Path(setting)
  if not path.is_dir():
    raise FileNotFoundError(f"config.ablation.ood_dir = {setting!r} is not a folder")
  return path


def check_losses(losses: Sequence[str]) -> None:
  """Refuses a config.losses that cannot train: each a loss spec, each once, one run folder each.

  A spec is a loss registered in gdc_jax.core.losses.LOSSES (the paper's four,
  or one that this process registered) or a weighted sum of them
  (losses.parse_loss_spec).

  Raises:
    ValueError: no loss, an unknown loss (the message names it and the
      registered ones), a malformed spec, a loss given twice, or two specs
      with one run folder (run_name).
  """
  losses = tuple(losses)
  prefix = f"config.losses = {losses!r}:"
  if not losses:
    raise ValueError(f"{prefix} name at least one loss, e.g. {LOSSES}")
  for spec in losses:
    try:
      losses_lib.parse_loss_spec(spec)
    except ValueError as error:
      raise ValueError(f"{prefix} {error} (a loss of your own: register it in "
                       "gdc_jax.core.losses.LOSSES before the ablation runs)") from None
  folders = {}
  for spec in losses:
    if losses.count(spec) > 1:
      raise ValueError(f"{prefix} {spec!r} is given twice; list each once")
    other = folders.setdefault(run_name(spec), spec)
    if other != spec:
      raise ValueError(f"{prefix} {other!r} and {spec!r} would train in one folder, "
                       f"runs/{run_name(spec)}")


def run_name(loss: str) -> str:
  """The folder of a loss spec under <workdir>/runs ('a+0.1*b' → 'a_0.1_b'): no shell characters."""
  return scoring.safe_name(loss)


def is_bounded(loss: str, bound_all: bool) -> bool:
  """The paper bounds only the normal-loss model (tanh); bound_all bounds all."""
  return bool(bound_all) or loss == "normal"


def loss_config(config: ml_collections.ConfigDict, loss: str,
                dataset_dir: str | Path) -> ml_collections.ConfigDict:
  """The training config of one loss: the shared config with loss, bound and dataset set."""
  out = ml_collections.ConfigDict(config.to_dict())
  out.loss = loss
  out.bounded = is_bounded(loss, config.bound_all)
  out.dataset_dir = str(dataset_dir)
  return out


def train_losses(config: ml_collections.ConfigDict, workdir: Path,
                 dataset_dir: Path) -> dict[str, dict[str, Any]]:
  """Trains one model per loss in <workdir>/runs/<run_name(loss)>; returns loss → results.

  Each result is train_and_evaluate's, with seconds, bounded and workdir added.
  """
  out = {}
  for loss in config.losses:
    run_dir = workdir / "runs" / run_name(loss)
    start = time.perf_counter()
    results = train.train_and_evaluate(loss_config(config, loss, dataset_dir), str(run_dir))
    results = dict(results, seconds=time.perf_counter() - start,
                   bounded=is_bounded(loss, config.bound_all), workdir=str(run_dir))
    logging.info("trained %s in %.0f s: best step %s", loss, results["seconds"],
                 results["best_step"])
    out[loss] = results
  return out


def plot_training_curves(path: str | Path, run_dirs: Mapping[str, Path],
                         labels: Mapping[str, str] | None = None) -> None:
  """Train loss (log scale), val PSNR and val capped-mean normal error against steps.

  Read from each run's metrics.jsonl (gdc_jax.training.train_log.MetricWriter). The dashed
  line in the PSNR panel is the 8-bit input's val PSNR.
  """
  plt = reports.pyplot()
  labels = labels or {}
  fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
  input_psnr = None
  for loss, run_dir in run_dirs.items():
    log_path = Path(run_dir) / "metrics.jsonl"
    if not log_path.is_file():
      continue
    records = formats.read_jsonl(log_path)
    train_rec = [r for r in records if r.get("split") == "train"]
    val_rec = [r for r in records if r.get("split") == "val"]
    label = labels.get(loss, loss)
    if train_rec:
      axes[0].plot([r["step"] for r in train_rec], [r["loss"] for r in train_rec], label=label)
    if val_rec:
      steps = [r["step"] for r in val_rec]
      curve = lambda key: [np.nan if r[key] is None else r[key] for r in val_rec]  # null: not finite
      axes[1].plot(steps, curve("psnr_db"), marker=".", label=label)
      axes[2].plot(steps, curve("capped_mean_deg"), marker=".", label=label)
      first = val_rec[0]
      if first["psnr_db"] is not None and first["psnr_gain_db"] is not None:
        input_psnr = first["psnr_db"] - first["psnr_gain_db"]
  if input_psnr is not None:
    axes[1].axhline(input_psnr, color="k", linestyle="--", linewidth=1, label="8-bit input")
  axes[0].set_yscale("log")
  for ax, title in zip(axes, ("train loss (each its own units)", "val PSNR (dB)",
                              "val capped-mean normal error (°)")):
    ax.set_xlabel("step")
    ax.set_title(title, fontsize=10)
  handles, names = axes[1].get_legend_handles_labels()  # every loss, and the 8-bit input
  fig.legend(handles, names, loc="lower center", ncol=min(len(names), 5), fontsize=8,
             frameon=False)
  fig.tight_layout(rect=(0, 0.1, 1, 1))
  formats.write_figure(path, fig)
  plt.close(fig)


def method_labels(losses: Sequence[str], bound_all: bool) -> dict[str, str]:
  """Table labels of the loss rows, e.g. 'L1 height (Eq. 5), unbounded'."""
  return {loss: f"{LOSS_LABELS.get(loss, loss)}, "
                f"{'bounded' if is_bounded(loss, bound_all) else 'unbounded'}" for loss in losses}


def test_sets(config: ml_collections.ConfigDict, dataset_dir: Path
              ) -> list[tuple[str, str, list[datasets.TestImage]]]:
  """[(key, title, images)]: the in-domain split and, if there is one, the out-of-domain folder."""
  ab = config.ablation
  split = ab.test_split
  if not datasets.split_exists(dataset_dir, split):
    logging.warning("dataset %s has no %r split; testing in-domain on 'val' (which also "
                    "early-stopped training)", dataset_dir, split)
    split = "val"
  crop = int(ab.test_crop) or None
  sets = [("in_domain", f"in-domain: {split} split of {dataset_dir.name}"
           + (f", {crop}² crops centred on the relief" if crop else ""),
           datasets.load_split(dataset_dir, split, crop, "center",
                                 int(ab.test_max_images) or None))]
  ood = resolve_ood_dir(ab.ood_dir)
  if ood is not None:
    ood_crop = int(ab.ood_crop) or None
    sets.append(("out_of_domain", f"out-of-domain: {ood}"
                 + (f", top-left {ood_crop}² crops" if ood_crop else ""),
                 testsets.load_folder(ood, ood_crop, "top-left",
                                        int(ab.ood_max_images) or None)))
  return sets


def _comparison_line(summary: Sequence[Mapping[str, Any]], losses: Sequence[str],
                     labels: Mapping[str, str]) -> str:
  """'Best loss … dB (+x over 8-bit); best baseline … dB' for one test set."""
  by_name = {row["method"]: row for row in summary}
  base = by_name[scoring.INPUT_METHOD]
  best_loss = scoring.best_method([by_name[k] for k in losses if k in by_name])
  best_baseline = scoring.best_method(
      [row for row in summary if row["method"] not in losses], exclude=[scoring.INPUT_METHOD])
  parts = []
  for kind, row in (("best loss", best_loss), ("best baseline", best_baseline)):
    if row is not None:
      parts.append(f"{kind}: {labels.get(row['method'], row['method'])} "
                   f"{row['psnr_db']:.2f} dB ({row['psnr_db'] - base['psnr_db']:+.2f} dB over the "
                   f"8-bit input), capped mean {row['capped_mean_deg']:.2f}° "
                   f"(8-bit {base['capped_mean_deg']:.2f}°)")
  return ("By PSNR, " + "; ".join(parts) + ". Baselines use the parameters tuned on the "
          "dataset's val split (below), on every test set.") if parts else ""


def _ranking(summary: Sequence[Mapping[str, Any]], losses: Sequence[str]) -> list[str]:
  """The losses of `summary` by PSNR, best first."""
  by_name = {row["method"]: row for row in summary}
  return sorted((k for k in losses if k in by_name and by_name[k]["psnr_db"] is not None),
                key=lambda k: -by_name[k]["psnr_db"])


def _loss_order(losses: Sequence[str], joiner: str = " > ") -> str:
  """'normal > L1 height > ...': the losses' short names (LOSS_LABELS without the equation)."""
  return joiner.join(LOSS_LABELS.get(k, k).split(" (")[0] for k in losses)


def scope_paragraph(config: ml_collections.ConfigDict, sets: Sequence[Mapping[str, Any]]) -> str:
  """What this run can and cannot show, from its size and its own in-domain ranking.

  The paper's ranking by PSNR (normal > height > gradient > Laplacian, PAPER_PSNR_DB) comes
  from the full network trained for about 20 hours; a run that ranks the losses otherwise, or
  leaves one below the 8-bit input, measures how fast each loss learns, not where it ends.
  """
  losses = [k for k in config.losses if k in PAPER_PSNR_DB]
  paper = sorted(losses, key=lambda k: -PAPER_PSNR_DB[k])
  size = (f"At most {config.steps} steps per loss of {models.describe(config)} (patch "
          f"{config.patch}, batch {config.batch})")
  if not sets or len(losses) < 2:
    return f"**What this run can show.** {size}; it ranks no losses."
  summary = sets[0]["summary"]
  by_name = {row["method"]: row for row in summary}
  ranked = _ranking(summary, losses)
  base = by_name[scoring.INPUT_METHOD]["psnr_db"]
  below = [k for k in ranked if base is not None and by_name[k]["psnr_db"] < base]
  found = (f"{sets[0]['key'].replace('_', '-')} PSNR ranks them {_loss_order(ranked)}"
           + (f" ({_loss_order(below, ', ')} below the 8-bit input)" if below else ""))
  if ranked == paper and not below:
    text = (f"**What this run can show.** {size} rank the losses as the paper does: {found}.")
  else:
    text = (f"**What this run can and cannot show.** {size} show that every loss trains and is "
            f"scored beside the baselines, not which loss is best: here {found}, which says how "
            "fast each loss starts to learn; the paper, with the full network trained for about "
            f"20 h, ranks them {_loss_order(paper)}.")
  if not config.ablation.release_test_sets:
    text += (f" The larger run is {LARGER_RUN}; it did not reproduce the paper's ranking "
             f"either ({LARGER_RUN_STUDY}).")
  return text


def report_markdown(config: ml_collections.ConfigDict, training: Mapping[str, Mapping[str, Any]],
                    sets: Sequence[Mapping[str, Any]], labels: Mapping[str, str],
                    tuned: Mapping[str, Mapping[str, Any]], seconds: float,
                    left_out: Sequence[str] = ()) -> str:
  """report.md: setup, what the run can show, what it left out, training table, one Tables 1–2
  style table per test set, figures."""
  lines = ["# Loss ablation (the paper's Tables 1–2)", ""]
  own = [k for k in config.losses if k not in LOSSES]
  lines.append(
      f"{models.describe(config)}; patch {config.patch}, batch "
      f"{config.batch}, lr {config.lr:g} ({config.schedule}), at most {config.steps} steps, "
      f"early stopping on val {config.early_stopping_metric} (patience {config.patience}); "
      f"seed {config.seed}. Bound: normal loss tanh-bounded"
      + (", all losses bounded (bound_all)" if config.bound_all else
         ", height/Laplacian/gradient unbounded as in the paper"
         + (f", {', '.join(own)} unbounded" if own else "")) + ".")
  lines.append(f"Total wall time {seconds / 60:.1f} min.")
  lines.append("")
  lines.append(scope_paragraph(config, sets))
  lines.append("")
  lines.append("**Left out:** " + ("; ".join(left_out) + "." if left_out else "nothing."))
  lines.append("")
  lines.append("## Training")
  lines.append("")
  header = ["loss", "bounded", "steps", "best step", "stopped early", "val PSNR (dB)",
            "val capped mean (°)", "train s"]
  rows = []
  for loss, res in training.items():
    best = res.get("best") or {}
    rows.append([labels.get(loss, loss), str(res["bounded"]), str(res["step"]),
                 str(res["best_step"]), str(res["stopped_early"]),
                 reports.format_cell(best.get("psnr_db", float("nan")), "psnr_db"),
                 reports.format_cell(best.get("capped_mean_deg", float("nan")),
                                        "capped_mean_deg"),
                 f"{res['seconds']:.0f}"])
  lines.append(reports.markdown_table(header, rows))
  lines.append("![training curves](training_curves.png)")
  lines.append("")
  for entry in sets:
    lines.append(f"## {entry['title']}")
    lines.append("")
    lines.append(f"{entry['images']} images. Averages over images; normal errors of the meshes "
                 "(Eq. 8–9): capped mean counts a face at 90° when its angle is ≥ 10°.")
    lines.append("")
    lines.append(reports.summary_markdown(entry["summary"], labels))
    lines.append(_comparison_line(entry["summary"], training, labels))
    lines.append("")
    lines.append(f"Per image: [{entry['dir']}/per_image.md]({entry['dir']}/per_image.md). "
                 f"PSNR histogram (Fig. 7): ![psnr]({entry['dir']}/psnr_histogram.png)")
    lines.append("")
    closeups = entry.get("closeups", [])
    if closeups:
      lines.append("Lit close-ups (truth, 8-bit, each method): "
                   + " ".join(f"![{Path(c).stem}]({entry['dir']}/closeups/{Path(c).name})"
                              for c in closeups[:2]))
      lines.append("")
  lines.append("## Baseline parameters (tuned on the val split)")
  lines.append("")
  for name, entry in tuned.items():
    score = entry.get("val_score")
    lines.append(f"- {name}: {entry['params']}"
                 + (f" (val {entry['metric']} {score:.4g}, {entry['grid_size']} candidates)"
                    if score is not None else " (no grid: defaults)"))
  lines.append("")
  lines.append("## The paper, for reference")
  lines.append("")
  lines.append(reports.markdown_table(
      ["loss", "PSNR (dB)", "mean normal error (°)"],
      [[LOSS_LABELS[k], f"{PAPER_PSNR_DB[k]:.2f}", f"{PAPER_MEAN_NORMAL_DEG[k]:.3f}"]
       for k in LOSSES]))
  lines.append("Averages over the paper's 32 test maps (1024², full GDCNet trained ~20 h); the "
               "8-bit input gives about 58.9 dB. Note the paper's 'average' normal error is the "
               "capped mean of Eq. 9.")
  return "\n".join(lines) + "\n"


def run_ablation(config: ml_collections.ConfigDict, workdir: str | Path,
                 no_ood_reason: str = "") -> dict[str, Any]:
  """Trains the losses, evaluates them with the baselines and writes the report (module docstring).

  config.losses: loss specs of gdc_jax.core.losses (check_losses), checked
    before anything is made: a loss of your own is registered in
    losses.LOSSES first.
  no_ood_reason: why config.ablation.ood_dir is '' (experiments.ablate_losses: the folder that
    'auto' names is missing), for the report's "Left out"; '' : none was given.

  Returns {"training": loss → results, "sets": [{"key", "title", "summary", ...}],
  "tuned": baseline → tuning, "labels": method → its label in the tables, "seconds": wall
  time, "left_out": what the report says it left out and why, "report": path of report.md,
  "report_text": its text, "dataset_dir": the dataset used}.
  """
  start = time.perf_counter()
  check_losses(config.losses)
  workdir = Path(workdir).absolute()
  workdir.mkdir(parents=True, exist_ok=True)
  dataset_dir = datasets.require_dataset_dir(config, "experiments.ablate_losses")
  ab = config.ablation
  training = train_losses(config, workdir, dataset_dir)
  labels = {scoring.INPUT_METHOD: "8-bit input", **method_labels(config.losses, config.bound_all)}

  model_methods = [comparators.checkpoint_method(loss, res["best_model"], tile=int(ab.tile) or None)
                   for loss, res in training.items()]
  left_out = left_out_notes(config, dataset_dir, no_ood_reason)
  if ab.release_test_sets:
    sets, csv_rows, tuned = evaluate_release_sets(config, model_methods, dataset_dir, workdir, labels)
  else:
    sets, csv_rows, tuned = _evaluate_one_tuning(config, model_methods, dataset_dir, workdir,
                                                 labels)

  plot_training_curves(workdir / "training_curves.png",
                       {loss: Path(res["workdir"]) for loss, res in training.items()}, labels)
  formats.write_csv(workdir / "ablation.csv", csv_rows,
               ["test_set", "method", "label", "images", *scoring.METRIC_KEYS])
  formats.write_csv(workdir / "training.csv",
               [{"loss": loss, "bounded": res["bounded"], "steps": res["step"],
                 "best_step": res["best_step"], "stopped_early": res["stopped_early"],
                 "seconds": res["seconds"],
                 **{f"val_{k}": (res.get("best") or {}).get(k) for k in
                    ("loss", "psnr_db", "capped_mean_deg", "mean_deg", "max_deg", "bad_percent")}}
                for loss, res in training.items()])
  seconds = time.perf_counter() - start
  report_text = report_markdown(config, training, sets, labels, tuned, seconds, left_out)
  formats.write_text(workdir / "report.md", report_text)
  results = {"training": training, "sets": sets, "tuned": tuned, "labels": labels,
             "seconds": seconds, "left_out": left_out, "report": str(workdir / "report.md"),
             "report_text": report_text, "dataset_dir": str(dataset_dir)}
  formats.write_json(workdir / "results.json", _jsonable(results))
  return results


def left_out_notes(config: ml_collections.ConfigDict, dataset_dir: Path,
                   no_ood_reason: str = "") -> list[str]:
  """What the run leaves out of the paper's setup, each with why: the out-of-domain set, the
  baselines that cannot run here, an in-domain test split the dataset lacks."""
  ab = config.ablation
  notes = []
  if resolve_ood_dir(ab.ood_dir) is None:
    notes.append("the out-of-domain test set (real height maps), because "
                 + (no_ood_reason or "config.ablation.ood_dir is '' (no folder given)"))
  baseline_names = (config.release.baselines if ab.release_test_sets and "release" in config
                    else ab.baselines)
  for name in baseline_names:
    if not baselines.get_baseline(name).available():
      notes.append(f"the baseline {name} ({baselines.get_baseline(name).description}), which "
                   "cannot run here (pip install 'gdc_jax[baselines]')")
  if not ab.release_test_sets and not datasets.split_exists(dataset_dir, ab.test_split):
    notes.append(f"the {ab.test_split!r} split, which the dataset lacks: the in-domain set is "
                 "the val split, which also early-stopped training")
  return notes


def _set_rows(key: str, summary, labels) -> list[dict[str, Any]]:
  """ablation.csv rows of one test set."""
  return [{"test_set": key, "label": labels.get(row["method"], row["method"]), **row}
          for row in summary]


def _closeups(report) -> list[str]:
  """The lit close-up files of an evaluation report."""
  return [str(p) for p in report["files"] if Path(p).parent.name == "closeups"]


def _evaluate_one_tuning(config, model_methods, dataset_dir: Path, workdir: Path, labels):
  """(sets, csv rows, tuned): baselines tuned once on val; the in-domain and out-of-domain sets."""
  ab = config.ablation
  val_images = datasets.load_split(dataset_dir, "val", int(ab.tune_crop) or None, "center",
                                     int(ab.tune_max_images) or None)
  baseline_methods = comparators.baseline_methods(
      list(ab.baselines), tune=True, val_images=val_images, metric=ab.tune_metric,
      cache_path=workdir / comparators.TUNED_PARAMS_JSON, source=f"{dataset_dir}:val")
  tuned = formats.read_json(workdir / comparators.TUNED_PARAMS_JSON) if ab.baselines else {}
  tuned = {m.name: tuned[m.name] for m in baseline_methods if m.name in tuned}
  methods = baseline_methods + model_methods
  sets, csv_rows = [], []
  for key, title, images in test_sets(config, dataset_dir):
    out_dir = workdir / f"eval_{key}"
    report = reports.run(images, methods, out_dir, num_closeups=int(ab.closeups),
                            closeup_px=int(ab.closeup_px), labels=labels, title=title)
    sets.append({"key": key, "title": title, "dir": out_dir.name, "images": len(images),
                 "summary": report["summary"], "closeups": _closeups(report)})
    csv_rows += _set_rows(key, report["summary"], labels)
  return sets, csv_rows, tuned


def evaluate_release_sets(config, model_methods, dataset_dir: Path, workdir: Path, labels):
  """(sets, csv rows, tuned) on the release's test sets (config.release.test_sets, one per part).

  Baselines are tuned on the val split of each set's part and their outputs
  cached as the release does (experiments.recipes.release.evaluate_methods:
  <workdir>/tuned_<part>.json and baseline_cache/), so a release workdir's
  tunings and outputs can be reused.
  """
  from experiments.recipes import release  # pylint: disable=g-import-not-at-top

  ood = resolve_ood_dir(config.ablation.ood_dir)
  by_set, results = release.evaluate_methods(config, model_methods, dataset_dir, workdir,
                                              workdir / "eval", ood, labels)
  sets, csv_rows = [], []
  for key, report in by_set.items():
    sets.append({"key": key, "title": results[key]["title"], "dir": f"eval/{key}",
                 "images": results[key]["images"], "summary": report["summary"],
                 "closeups": _closeups(report)})
    csv_rows += _set_rows(key, report["summary"], labels)
  return sets, csv_rows, release.tuned_params(workdir)


def _jsonable(value):
  """Numbers, strings, lists and dicts only (numpy scalars → float, NaN and ±inf → None)."""
  if isinstance(value, dict):
    return {str(k): _jsonable(v) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [_jsonable(v) for v in value]
  if isinstance(value, (np.floating, float)):
    value = float(value)
    return value if np.isfinite(value) else None
  if isinstance(value, np.integer):
    return int(value)
  return value
