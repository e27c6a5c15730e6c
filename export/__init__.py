"""Export: torch models and training, ONNX fp32/int8, the MCU payload and model report.

Uses recordings/ (training windows) and runtime/ (the payload format the
firmware loads). torch is imported only inside this package's functions.
"""
