"""Data model (frames, sequences, tracks) and the real LiDAR formats (KITTI, PCD/PLY, MCAP)."""
