"""Offline refinement of tracks: keyframe gap-filling, smoothing, and the review queue."""
