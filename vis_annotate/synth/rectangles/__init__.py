"""The 2D videos: moving textured rectangles over a panning background."""
