"""The synthetic head-IMU generator (``pluto data synth``): behaviour →
kinematics → sensors → both dataset flavours plus the truth side files."""
