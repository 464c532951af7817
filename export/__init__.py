"""torch -> ONNX: freezes a policy checkpoint into a checked model bundle (``lm-export``)."""
