//! Checkpoint loading (PyTorch zip-pickle and safetensors) and architecture checks.
