# @package model.vae50
# The paper's masked VAE with a resnet50 encoder (Schmid et al. 2022): `-S model=vae50` trains only
# this variant, `-S model.vae50.bottleneck=512` ablates it. Every conf/model file has the same keys.
kind: vae
seeds: 0                        # 0 = train.seeds
input_size: null                # [H, W] this variant's input; null = train.input_size
backbone: resnet50              # torchvision encoder, randomly initialised unless `weights` is set
bottleneck: 256                 # latent size n (the paper: 256 or 512)
decoder_channels: [256, 128, 64, 32, 16]  # one 2x upsampling stage each: input H, W must be multiples of 2**5 = 32
decoder_upsample: nearest       # nearest | bilinear (upsample + 3x3 conv) | transposed (4x4 stride-2 conv)
norm: batch                     # batch (BatchNorm) | group (GroupNorm: batch-independent)
photometric: scale             # per-image grey-world normalisation of input and target; none = the paper (docs/risk_models.md "The VAE preset, 2026-12-22")
weights: ""                     # optional local torchvision resnet50 state_dict; nothing is downloaded
features: [a_centred, b_centred, L_std5, L_std11]   # (density keys: unused by a VAE)
components: 6
covariance: full
reg_covar: 1.0e-3
pixels_per_frame: 2000
max_iter: 200
inits: 1                        # EM runs from different seeded starts; the most likely is kept
trim: 0.05                      # share of least likely training pixels dropped, then refit
shadows: 0.0                    # share of driven-pixel samples taken from copies with synthetic cast shadows (0 = off)
exclude_hood: false             # (density key: unused by a VAE)
threshold: driven_p95           # label-free threshold: p95 of the validation driven-pixel errors (all_p75 not better for the VAE, README)
