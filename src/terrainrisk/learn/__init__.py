"""Layer 4, learn: the VAE, dataset, training, export, risk and predict (imports core, io, terrain)."""
