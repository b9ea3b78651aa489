"""Foreign agents: ONNX models and other formats brought in by users, converted and checked before use."""
