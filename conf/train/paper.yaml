# The paper's setting (Schmid et al. 2022, Sec. IV): Adam, lr 1e-4, batch 4, 224x224, 100 epochs, best
# model by validation loss. Meant for a GPU (`-S train=paper`); on a 2-core CPU it takes many hours.
# Same keys as conf/train/default.yaml.
seed: 0                   # split, initial weights, shuffling, latent noise (first seed)
seeds: 3                  # seeds per site and variant (seed, seed+1, ...): figures are mean +- std
input_size: [224, 224]    # [H, W] as in the paper
epochs: 100
batch_size: 4             # global batch (split over DDP processes)
lr: 1.0e-4                # Adam
lr_schedule: constant    # constant (the paper) | cosine: lr falls to 0 along a half cosine over the steps
weight_decay: 0.0
beta: 0.01                # KL weight (KL summed over latent dims / (w*h))
loss_norm: pixels         # pixels: 1/(w h) sum m*e (the paper) | mask: mean error inside the mask
val_fraction: 0.2
split: random             # random (the paper) | time_blocks (contiguous blocks, no near-duplicate leakage)
split_blocks: 10
min_mask_share: 0.01      # frames with less driven area are left out (and counted in metrics.json)
select: best              # best (lowest validation loss) | last
ema_decay: 0.0            # moving average of the weights per step (0 = off, the paper; docs/risk_models.md "The VAE preset, 2026-12-22")
# no augmentation in the paper (conf/train/default.yaml explains the keys)
augment_flip: 0.0         # probability of a left-right mirror of frame and mask
augment_shift: 0.0        # largest circular horizontal shift, fraction of the width
shuffle: true
device: auto              # auto | cpu | cuda
amp: true                 # float16 autocast + GradScaler on CUDA only
num_workers: 4            # DataLoader workers
pin_memory: true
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
