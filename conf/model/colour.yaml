# @package model.colour
# The floor every learned model must beat: a Gaussian mixture (6 components, full
# covariance) over per-pixel CIELAB colour and the 5x5 local std of L, fitted on the driven
# pixels, scored as negative log-likelihood. Every conf/model file has the same keys.
kind: density
seeds: 0                        # 0 = train.seeds
input_size: null                # [H, W] this variant's input; null = train.input_size
features: [L, a, b, L_std5]
components: 6
covariance: full
reg_covar: 1.0e-3
pixels_per_frame: 2000
max_iter: 200
inits: 1                        # EM runs from different seeded starts; the most likely is kept
trim: 0.0                       # the plain fit the issue defines (density: 0.05)
shadows: 0.0                    # the plain fit the issue defines: no augmentation
exclude_hood: false             # the plain fit the issue defines: every pixel counts
threshold: driven_p95           # label-free threshold: p95 of the validation driven-pixel errors (all_p75 measured worse for this model, README)
backbone: resnet18              # (VAE keys: unused by a density model)
bottleneck: 256
decoder_channels: [256, 128, 64, 32, 16]
decoder_upsample: nearest
norm: batch
photometric: none
weights: ""
