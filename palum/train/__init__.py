"""Training: the loop and its log, the data it samples, paired samples and augmentation, validation."""
