"""Recordings: the Pluto dataset format (raw and motion-detector flavours),
validation, labels from motion capture, md-flavour preprocessing and the
synthetic head-IMU generator."""
