"""SEMIM (M²-Track Sec. 4): pseudo-label-based motion augmentation and the cycle-consistent loss."""
