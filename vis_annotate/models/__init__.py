"""The networks' side of the pipeline: the segmenters (:mod:`.segment`: detections imported from
a COCO JSON, or Mask R-CNN), where and how the torch models run (:mod:`.inference`: device,
precision) and their weights, from local files only (:mod:`.weights`, insta-dm's encoder loads
through it too). The flow methods, RAFT among them, are :mod:`vis_annotate.flow`."""

from vis_annotate import lazy_face

__getattr__, __all__ = lazy_face(
    __name__,
    {
        "segment": ["Segmenter", "CocoJsonSegmenter", "MaskRCNNSegmenter", "SEGMENTERS", "build_segmenter"],
        "inference": ["PRECISIONS", "Runtime", "check_device_name"],
        "weights": ["cached_weights_path", "weights_path", "load_weights", "file_sha256", "file_record"],
    },
)
