# @package model.density
# The default risk model (terrainrisk.learn.density): a Gaussian mixture over a shadow-invariant
# chromaticity (lc_inv_mean3: log(R/G) + log(B/G) of linear RGB, minus the image's median, averaged
# over 3x3 against the camera noise that grows in dark pixels; the direction orthogonal to the
# sun-to-sky-only shift, so about unchanged across a sky-lit cast shadow), the chromaticity's
# other direction (lc_rg_centred: log(R/G) minus the image's median; dark sky-lit foliage can share
# the sunlit track's lc_inv, and differs from it, and from the track in shadow, here) and texture
# (L_std5: the local std of L in a 5x5 window; L_minstd5 and L_minstd11: the least textured 5x5
# and 11x11 windows holding the pixel, so ground beside a shrub or at a shadow's edge is not
# textured by that edge), fitted on the driven pixels, with the vehicle's hood left out of the
# medians and windows (exclude_hood). The features and the hood's exclusion were chosen on the
# held-out sites: redclay, meadow and saltpan; L_minstd5 with moor and steppe too; lc_rg_centred
# on 2026-12-24 on nine sites, after taiga, a forest site on which the four others gave 0.842
# in-site (autumn was written after the first screening; docs/risk_models.md "A forest site").
# Translation-equivariant and
# robust to a site's soil colour and exposure; see README "Risk models". Every conf/model file has
# the same keys.
kind: density
seeds: 0                        # 0 = train.seeds
input_size: [192, 320]          # [H, W]: twice train.input_size; better in all 8 held-out cells (README "Risk models")
features: [lc_inv_mean3, L_std5, L_minstd5, L_minstd11, lc_rg_centred]   # names: terrainrisk.learn.density
components: 6                   # mixture components
covariance: full                # full | diag
reg_covar: 1.0e-3               # added to the covariance diagonal (standardised units)
pixels_per_frame: 2000          # driven pixels drawn per training frame for the fit
max_iter: 200                   # EM iterations at most
inits: 1                        # EM runs from different seeded starts; the most likely is kept
trim: 0.05                      # share of least likely training pixels dropped, then refit
shadows: 0.0                    # share of driven-pixel samples taken from copies with synthetic cast shadows (0 = off)
exclude_hood: true              # image medians and window statistics over the scene only, not the hood (sensors.camera.hood_polygon)
threshold: all_p75              # label-free threshold: p75 of the errors of ALL validation pixels (chosen on redclay/meadow, README "Risk models")
backbone: resnet18              # (VAE keys: unused by a density model)
bottleneck: 256
decoder_channels: [256, 128, 64, 32, 16]
decoder_upsample: nearest
norm: batch
photometric: none
weights: ""
