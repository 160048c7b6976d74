"""insta_dm: self-supervised monocular depth, ego-motion and per-object motion in dynamic scenes.

A PyTorch re-implementation of "Learning Monocular Depth in Dynamic Scenes via Instance-Aware
Projection Consistency" (Lee et al., AAAI-21). Cameras, poses and the inverse and forward
warps live in :mod:`insta_dm.geometry`.
"""
