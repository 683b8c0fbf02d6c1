# The embedded default, sized for a 2-core CPU: the VAE (ResNet18-256, 96x160 input) trains in
# about a minute per seed on ~150 frames (8 epochs of ~5 s, + loading, calibration, export).
# `-S train=paper` selects the paper's setting (conf/train/paper.yaml). Both files have the same keys.
seed: 0                   # split, initial weights, shuffling, latent noise (first seed)
seeds: 3                  # seeds per site and variant (seed, seed+1, ...): figures are mean +- std
input_size: [96, 160]     # [H, W] model input (multiples of 2**len(model.decoder_channels)); keeps the camera's ~1.6 aspect
# epochs: the VAE's AUROC on held-out sites peaks within its first ~12 epochs and then falls as
# the decoder learns where the driven stripe lies in the image (steppe, one seed: 0.82 at epoch 8,
# 0.51 at 40); 8 was chosen on the steppe and saltpan models over 3 seeds (docs/risk_models.md
# "How long to train the VAE"); the paper trains 100 (conf/train/paper.yaml)
epochs: 8
batch_size: 8             # global batch (split over DDP processes)
lr: 1.0e-3                # Adam
lr_schedule: constant    # constant (the paper) | cosine: lr falls to 0 along a half cosine over the steps
weight_decay: 0.0
beta: 0.01                # KL weight (KL summed over latent dims / (w*h))
loss_norm: pixels         # pixels: 1/(w h) sum m*e (the paper) | mask: mean error inside the mask
val_fraction: 0.2
split: random             # random (the paper) | time_blocks (contiguous blocks, no near-duplicate leakage)
split_blocks: 10
min_mask_share: 0.01      # frames with less driven area are left out (and counted in metrics.json)
select: best              # best (lowest validation loss) | last
ema_decay: 0.99           # moving average of the weights per step, validated and kept (0 = off, the paper; docs/risk_models.md "The VAE preset, 2026-12-22")
# augmentation (not in the paper): mirrored and circularly shifted frames put the driven stripes
# at many image columns, so the decoder learns to reconstruct terrain beyond them. Measured on
# mojave (in-site AUROC 0.46 -> 0.83); 0 and 0 reproduce the paper's training.
augment_flip: 0.5         # probability of a left-right mirror of frame and mask
augment_shift: 0.3        # largest circular horizontal shift, fraction of the width
shuffle: true
device: auto              # auto | cpu | cuda
amp: true                 # float16 autocast + GradScaler on CUDA only
num_workers: 0            # DataLoader workers
pin_memory: false
threads: 0                # torch CPU threads (0 = default)
cache_frames: true        # keep decoded, resized frames in memory
resume: true              # continue from models/<site>/checkpoints when params, data and the training code (terrainrisk.learn.training.WEIGHT_CODE, torch) match
keep_checkpoints: 2
checkpoint_interval_s: 60.0   # write the ~200 MB resume state after an epoch only when 60 s have passed since the last (and after the last epoch); 0 = every epoch
grid_images: 4            # validation frames in the per-epoch input | reconstruction | error grid (dvclive)
calibration_percentiles: [50.0, 90.0, 95.0, 99.0, 99.9]
risk_scale_percentile: 99.0      # risk = 1 - exp(-error / scale), scale = this percentile of driven val errors
# the label-free threshold is a model setting: model.<variant>.threshold (conf/model)
export_onnx: true
onnx_opset: 17
export_onnx_int8: true    # VAE: also model_int8.onnx (int8, calibrated on training frames; predict --backend onnx-int8)
int8_calibration_frames: 32
export_tolerance: 1.0e-3  # largest |exported - eager| accepted on the [0, 1] error map (float32 kernels differ by ~1e-6 in features)
# site adaptation (README "Site adaptation"): start from another site's model and learn the new
# site from its labels; `drive_seconds` limits the new driving used (the adaptation curve)
init_from: ""             # a models/<site>/<variant>/model.pt of the same variant ('' = from scratch)
adapt_relevance: 16.0     # density: a component moves n / (n + r) of the way to the new pixels
drive_seconds: 0.0        # use only the first N s of each bag's frames (0 = all)
