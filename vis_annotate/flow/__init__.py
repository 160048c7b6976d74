"""Motion between frames: optical flow and the warps of masks by it (:mod:`.methods`), every flow
setting (:mod:`.config`), and the forward-backward check of which pixels stay visible
(:mod:`.occlusion`)."""

from vis_annotate import lazy_face

__getattr__, __all__ = lazy_face(
    __name__,
    {
        "config": ["FlowConfig", "RAFT_ITERS", "flow_fields"],
        "methods": [
            "FlowMethod", "DISFlow", "RaftFlow", "DIS_PRESETS", "build_flow",
            "warp_backward", "flow_targets", "sample_at", "warp_masks",
        ],  # fmt: skip
        "occlusion": ["OCCLUSION_RULES", "non_occluded"],
    },
)
