"""Video sources: where frames and intrinsics come from."""

from vis_annotate.sources.folder import FolderSource, Sequence, read_cam

__all__ = ["FolderSource", "Sequence", "read_cam", "build_source"]


def build_source(name: str, root, **options):
    """Source by name. ``folder``: ``INPUT/<seq>/`` frame folders (also SC-SfMLearner prepared
    KITTI / Cityscapes scenes, which have that layout)."""
    if name == "folder":
        return FolderSource(root, **options)
    raise ValueError(f"unknown source {name!r}: expected 'folder'")
