"""Speed of GDCNet and UNet against PyTorch and against the machine's matmul limit.

Entry point: ``python -m benchmarks.run`` (see benchmarks/run.py); modules:
flops (hand-counted FLOPs), timing (medians, spread, peak resident memory),
torch_peer (the same networks in PyTorch, weights copied from Flax), suite
(the measurements), report (ratios, table, targets, JSON). The PyTorch peer
runs exactly the windows and batches of
gdc_jax.restoration.inference.tiled_restore (its apply_fn), so the time ratio
compares the two networks on the same work. The 'unet' part (issue 26) times
the UNet of experiments/configs/unet.py against GDCNet w32 d8 and against its
torch peer per image size, and reports issue 26's targets as met or missed.

What the measurements said on a 2-core AVX2 CPU (AMD EPYC, no AVX-512, no
bf16 units, 8 MB L3, about 7 GB/s of memory bandwidth; jax 0.10.2, torch
2.13.0+cpu), and what was kept:
  * XLA CPU sends 3×3 convolutions of 32+ channels to YNNPACK by default;
    its own Eigen convolution is faster for GDCNet (one 256² conv: C = 32
    39 → 66 GFLOP/s, C = 64 66 → 76; the default train step 51.5 → 16.9 s).
    Kept: gdc_jax/compile_options.py compiles GDCNet's jitted functions with
    that option, per computation (no XLA_FLAGS).
  * restore padded every batch to batch_size windows, so a one-window image
    ran beside a copy of itself (2× the work at 256² with batch 2). Kept:
    inference.plan_windows shrinks the batch to the fewest windows per call.
  * Per pixel, a network call costs about the same from 256² to 1024²
    windows, so the tile lever is the overlap (2·halo = 70 px at d = 16).
    Kept: tile 1024, batch 1 (a 1024² image is one window: 38.5 → 33.2 s at
    width 64), and a halo equal to the exact dependency radius 2d + 3
    (the former 8-pixel margin cost 16 px per seam): 3600×2500 computes
    1.12× its pixels instead of 1.24×.
  * Tried, not kept: the --xla_cpu_experimental_{xnn,onednn}_fusion_type
    and --xla_cpu_use_onednn options (no change to the compiled
    convolutions); YNNPACK's fused convolution + elementwise (bias, relu)
    (slower: 25 and 64 GFLOP/s for the w32 / w64 network); Winograd
    F(2×2, 3×3) and F(4×4, 3×3) written as XLA ops (the transforms are
    memory-bound at this bandwidth: 80–125 ms against 61 ms for one direct
    256²×64 conv); im2col and shifted-matmul forms (14–22 GFLOP/s);
    bfloat16 (no native bf16 here).
  * The dilated architecture (gdc_jax.core.models.DilatedNet, same FLOPs, 127 px
    receptive field at w32 d8 against 39): XLA's Eigen convolution runs
    dilation 2–8 at 0.67–0.75× the GFLOP/s of dilation 1 for one 256² conv
    of C = 32, 0.87–0.94× at 1024²; restore costs 1.15× (256²) and 1.26× (1024²) GDCNet's time
    per pixel (minima of 11 interleaved calls on a loaded machine; medians
    1.15× and 1.75×). Space-to-batch (a dilated conv as an undilated one on
    r² sub-images) ran at 0.8–0.9× the rate of XLA's own dilation. Kept:
    XLA's dilated convolution.
  * What is left at 256² (one window, no overlap to save): the 3×3 kernels
    themselves. XLA's Eigen convolution reaches about 81 GFLOP/s at C = 64
    and 66 at C = 32 against oneDNN's 84–90 in PyTorch, and the bias/relu and
    residual passes between convolutions (opaque library calls, so nothing
    fuses into them) cost about 17% (w32) and 10% (w64) of a 256² call.
"""
