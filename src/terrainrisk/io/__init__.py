"""Layer 2, io: bags, images, PointCloud2, TF, PCD and poses (imports core only)."""
