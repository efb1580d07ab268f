"""LiDAR mapping: TSDF fragments, ICP, pose graph, FGR alignment, floor plan (the only Open3D user)."""
