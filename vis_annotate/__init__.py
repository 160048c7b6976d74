"""vis-annotate: offline video instance segmentation annotation for self-supervised depth training."""

__version__ = "0.1.0"
