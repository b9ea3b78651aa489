"""Foreign agents: ONNX graphs, safetensors of our network family and black-box Python policies, checked on import."""
