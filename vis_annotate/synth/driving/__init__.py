"""The 3D driving scenes: a ray-cast street with traffic, true depth, poses and object motion."""
