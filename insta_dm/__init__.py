"""insta_dm: self-supervised monocular depth, ego-motion and per-object motion in dynamic scenes.

A PyTorch re-implementation of "Learning Monocular Depth in Dynamic Scenes via Instance-Aware
Projection Consistency" (Lee et al., AAAI-21), trained on the video instance segmentation datasets
``vis-annotate`` writes. Cameras, poses and the inverse and forward warps live in
:mod:`insta_dm.geometry`, the loss terms in :mod:`insta_dm.losses`, the instance-aware view synthesis
in :mod:`insta_dm.synthesis`, the objective in :mod:`insta_dm.model`, the run's configuration in
:mod:`insta_dm.config`, the schedule in :mod:`insta_dm.train`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vis-annotate")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
