"""The VQ-ACE action-chunk tokenizer: configuration, model, quantisers, TensorDict modules, hub and ONNX export.

``REFERENCE``, ``REFERENCE_UNCONDITIONAL`` and ``REFERENCE_VAE`` are the folders of the tokenizers shipped in the
package (:mod:`vqace.policies.vqace.reference`): ``VQACETokenizer.from_pretrained(REFERENCE)``.
"""

from vqace.policies.vqace.configuration_vqace import VQACEConfig
from vqace.policies.vqace.modeling_vqace import VQACETokenizer
from vqace.policies.vqace.reference import REFERENCE, REFERENCE_UNCONDITIONAL, REFERENCE_VAE

__all__ = ["REFERENCE", "REFERENCE_UNCONDITIONAL", "REFERENCE_VAE", "VQACEConfig", "VQACETokenizer"]
