"""PDFactor training pipeline (PyTorch): the network twin of src/core/model, weights export in the
Rust layout, and the training loss. See docs/training.md."""

from .config import ACTION_DIM, POINT_IN_DIM, PROPRIO_DIM, DiffusionConfig, ModelConfig
from .model import CloudBatch, Encoded, PDFactor, tensor_specs

__all__ = [
    "ACTION_DIM", "POINT_IN_DIM", "PROPRIO_DIM", "DiffusionConfig", "ModelConfig",
    "CloudBatch", "Encoded", "PDFactor", "tensor_specs",
]
