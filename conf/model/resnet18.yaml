# The masked VAE with a ResNet18 encoder (Schmid et al. 2022). Same keys as resnet50.yaml, so
# `dvc exp run -S model=resnet50 -S model.bottleneck=512` switches the variant.
backbone: resnet18              # torchvision encoder, randomly initialised unless `weights` is set
bottleneck: 256                 # latent size n (the paper: 256 or 512)
decoder_channels: [256, 128, 64, 32, 16]  # one 2x upsampling stage each: input H, W must be multiples of 2**5 = 32
decoder_upsample: nearest       # nearest | bilinear (upsample + 3x3 conv) | transposed (4x4 stride-2 conv)
norm: batch                     # batch (BatchNorm) | group (GroupNorm: batch-independent)
weights: ""                     # optional local torchvision resnet18 state_dict; nothing is downloaded
