"""Layer 3, terrain: LiDAR clouds, occlusion, self-supervised labels, scoring (imports core, io)."""
