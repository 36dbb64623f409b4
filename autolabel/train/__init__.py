"""Training: pair specs, augmentation, targets and the pair dataset."""
