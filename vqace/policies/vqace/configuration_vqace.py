"""Configuration of the VQ-ACE action-chunk tokenizer (paper section 3.B, DESIGN.md "Tokenizer").

A plain dataclass that validates itself on construction and round-trips through JSON (``to_dict`` / ``from_dict``).
Every error names the offending field, so a typo in a recipe's YAML or a hub ``config.json`` fails in one line.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from vqace.errors import InputError, reject_unknown_fields
from vqace.hand import joints as _joints

#: Version of the checkpoint layout (config.json + model.safetensors). Bump when the state dict changes meaning.
FORMAT_VERSION = 1

#: How the tokenizer's stacks get position information (see ``VQACEConfig.position_scheme``).
POSITION_SCHEMES = ("input", "every_layer")

#: Quantiser names understood by :func:`vqace.policies.vqace.quantizers.build_quantizer`.
QUANTIZERS = ("ema_vq", "vae", "fsq", "rvq")


def _default_joint_names() -> list[str]:
    return list(_joints.JOINT_NAMES)


def _default_ctrlrange() -> list[list[float]]:
    return _joints.CTRL_RANGE.tolist()


@dataclass
class VQACEConfig:
    """Hyperparameters and compatibility record of a VQ-ACE tokenizer.

    Defaults are the paper's: a 1 s chunk (50 steps at 50 Hz) of the 11 actuated joints is encoded into 5 tokens,
    each one of 4 codes (10 bits per chunk).

    Attributes:
        chunk_size: Steps per action chunk (n in the paper).
        action_dim: Joints per step; must equal ``len(joint_names)``.
        num_tokens: Latent tokens per chunk (m in the paper).
        latent_dim: Dimension of each latent token (16 for VQ; the paper's VAE ablation uses 6, see :meth:`vae`).
        codebook_size: Distinct values one token takes, for every quantiser (``fsq``: ``prod(fsq_levels)``,
            ``rvq``: ``per_level ** rvq_depth``).
        n_layers / n_heads / d_model / dim_feedforward / dropout: Size of the encoder and of the decoder stack
            (post-norm, ReLU ``nn.TransformerEncoderLayer``).
        attention_dropout: Dropout on the attention weights; ``None`` (default) = ``dropout``, exactly what
            ``nn.TransformerEncoderLayer`` does. 0 lets training use the fused attention kernel (faster on the CPU).
        commitment_weight: Weight of the commitment loss ||z - sg(z_q)||^2 next to the L1 reconstruction loss.
        ema_decay: Decay of the EMA codebook statistics.
        dead_code_steps: A code unused for this many updates is replaced by the batch input farthest from its code.
        conditional: Condition encoder and decoder on q_t. ``False`` is the paper's unconditional ablation.
        encoder_causal: Time-causal encoder: token k stands for steps [k n/m, (k+1) n/m) of the chunk; latent k
            sees the steps up to its segment's end in the encoder, and decoder step t sees the latents whose
            segment began at or before t (so the first n/m steps depend on token 0 only).
        decoder_causal: Time-causal decoder: output step t never depends on inputs of later steps.
        position_scheme: ``"input"`` (default): positions are added once to the input tokens (a ``config.json``
            without this field loads as ``"input"``). ``"every_layer"``: the VQ-ACE authors' (DETR-style)
            transformer: position embeddings (the actions' sinusoidal PE in the encoder, the 5 learned latent PEs
            in the decoder) are added to the queries and keys of every attention layer, values carry content only,
            and every learned token (encoder queries, latent PEs, decoder step queries) starts at N(0, 1). Over 3
            seeds (small preset, 400 steps, demo data and the 12 Leap BVH clips) ``"input"`` had the lower
            validation L1 on both and the better short chunk (docs/results.md, "Tokenizer scheme comparisons
            (issue 9)"); ``"every_layer"`` stays as the authors' configuration, for comparisons with their code.
        decode_residual: Decode chunks relative to q_t: the encoder sees the motion ``(a_i - q_t)`` and the decoder
            outputs ``q_t + residual_scale * delta`` (both in the [-1, 1] normalised units), with the output layer
            zero-initialised, so an untrained tokenizer predicts "hold q_t". Needs ``conditional``. ``False``: the
            decoder outputs the absolute chunk, as the authors do.
        residual_scale: Size of one output unit of the residual decoder, in normalised units (``decode_residual``).
        short_chunk_steps: Steps of the one-token short chunk (:meth:`VQACETokenizer.decode_short`, the RL
            section's action; also its ONNX export and TensorDict module), at most ``chunk_size``.
        quantizer: ``"ema_vq"`` (paper), ``"vae"`` (continuous ablation, KL loss), ``"fsq"`` or ``"rvq"``.
        codebook_per_token: ``ema_vq`` only: one codebook of ``codebook_size`` codes per token position instead of
            the paper's one codebook shared by all tokens (same bits per chunk; see docs/tokenizer.md).
        kl_weight: Weight of the KL term (``vae``), KL summed over tokens and dims, averaged over the batch.
        fsq_levels: Levels per FSQ dimension (``fsq``); ``prod`` must equal ``codebook_size``.
        rvq_depth: Residual VQ stages (``rvq``); each stage has ``codebook_size ** (1 / rvq_depth)`` codes.
        laplace_eps: Laplace smoothing epsilon of the EMA cluster sizes.
        joint_names: Joint names in actuator order the model was trained for.
        ctrlrange: ``(action_dim, 2)`` ctrl ranges (rad) of those joints; the default normalisation range.
        fps: Control rate the chunks were sampled at.
        format_version: Checkpoint layout version (see :data:`FORMAT_VERSION`).
    """

    chunk_size: int = 50
    action_dim: int = 11
    num_tokens: int = 5
    latent_dim: int = 16
    codebook_size: int = 4
    n_layers: int = 3
    n_heads: int = 4
    d_model: int = 128
    dim_feedforward: int = 512
    dropout: float = 0.1
    attention_dropout: float | None = None
    commitment_weight: float = 0.1
    ema_decay: float = 0.99
    dead_code_steps: int = 256
    conditional: bool = True
    encoder_causal: bool = False
    decoder_causal: bool = True
    position_scheme: str = "input"
    decode_residual: bool = False
    residual_scale: float = 0.25
    short_chunk_steps: int = 10
    quantizer: str = "ema_vq"
    codebook_per_token: bool = False
    kl_weight: float = 1e-3
    fsq_levels: list[int] = field(default_factory=lambda: [2, 2])
    rvq_depth: int = 2
    laplace_eps: float = 1e-5
    joint_names: list[str] = field(default_factory=_default_joint_names)
    ctrlrange: list[list[float]] = field(default_factory=_default_ctrlrange)
    fps: float = 50.0
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        def fail(name: str, what: str) -> None:
            raise InputError(f"VQACEConfig.{name}: {what} (got {getattr(self, name)!r})")

        for name in ("chunk_size", "action_dim", "num_tokens", "latent_dim", "codebook_size", "n_layers",
                     "n_heads", "d_model", "dim_feedforward", "dead_code_steps", "rvq_depth", "format_version",
                     "short_chunk_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                fail(name, "must be a positive integer")
        for name in ("conditional", "encoder_causal", "decoder_causal", "codebook_per_token", "decode_residual"):
            if not isinstance(getattr(self, name), bool):
                fail(name, "must be true or false")
        for name in ("dropout", "commitment_weight", "kl_weight", "laplace_eps", "fps", "residual_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                fail(name, "must be a finite number")
            setattr(self, name, float(value))
        if not 0.0 <= self.dropout < 1.0:
            fail("dropout", "must be in [0, 1)")
        if self.attention_dropout is not None:
            if isinstance(self.attention_dropout, bool) or not isinstance(self.attention_dropout, (int, float)) \
                    or not 0.0 <= self.attention_dropout < 1.0:
                fail("attention_dropout", "must be null or a number in [0, 1)")
            self.attention_dropout = float(self.attention_dropout)
        if self.commitment_weight < 0 or self.kl_weight < 0:
            fail("commitment_weight" if self.commitment_weight < 0 else "kl_weight", "must be >= 0")
        if not 0.0 < self.ema_decay < 1.0:
            fail("ema_decay", "must be in (0, 1)")
        if self.laplace_eps <= 0:
            fail("laplace_eps", "must be > 0")
        if self.fps <= 0:
            fail("fps", "must be > 0")
        if self.residual_scale <= 0:
            fail("residual_scale", "must be > 0")
        if self.decode_residual and not self.conditional:
            fail("decode_residual", "needs conditional=True (the chunk is decoded relative to q_t)")
        if self.short_chunk_steps > self.chunk_size:
            fail("short_chunk_steps", f"must be <= chunk_size={self.chunk_size}")
        if self.d_model % self.n_heads:
            fail("n_heads", f"must divide d_model={self.d_model}")
        if self.format_version > FORMAT_VERSION:
            fail("format_version", f"is newer than this vqace understands ({FORMAT_VERSION}); upgrade vqace")
        if self.position_scheme not in POSITION_SCHEMES:
            fail("position_scheme", f"must be one of {list(POSITION_SCHEMES)}")
        if self.quantizer not in QUANTIZERS:
            fail("quantizer", f"must be one of {list(QUANTIZERS)}")
        if self.codebook_per_token and self.quantizer != "ema_vq":
            fail("codebook_per_token", f"applies to quantizer 'ema_vq' only (quantizer is {self.quantizer!r})")
        if self.quantizer in ("ema_vq", "rvq") and self.codebook_size < 2:
            fail("codebook_size", "must be >= 2")
        if self.quantizer == "fsq":
            levels = list(self.fsq_levels)
            if not levels or any(isinstance(v, bool) or not isinstance(v, int) or v < 2 for v in levels):
                fail("fsq_levels", "must be a non-empty list of integers >= 2")
            if math.prod(levels) != self.codebook_size:
                fail("fsq_levels", f"product must equal codebook_size={self.codebook_size}")
            self.fsq_levels = levels
        if self.quantizer == "rvq":
            per = round(self.codebook_size ** (1.0 / self.rvq_depth))
            if per < 2 or per**self.rvq_depth != self.codebook_size:
                fail("rvq_depth", f"codebook_size={self.codebook_size} must be k ** rvq_depth with k >= 2")
        if not isinstance(self.joint_names, (list, tuple)) or not all(isinstance(n, str) for n in self.joint_names):
            fail("joint_names", "must be a list of joint names")
        self.joint_names = list(self.joint_names)
        if len(self.joint_names) != self.action_dim:
            fail("joint_names", f"must have action_dim={self.action_dim} entries")
        if len(set(self.joint_names)) != len(self.joint_names):
            fail("joint_names", "has duplicates")
        try:
            rng = [[float(lo), float(hi)] for lo, hi in self.ctrlrange]
        except (TypeError, ValueError):
            fail("ctrlrange", "must be a list of [low, high] pairs")
        if len(rng) != self.action_dim or any(not (lo < hi) for lo, hi in rng):
            fail("ctrlrange", f"must be {self.action_dim} pairs [low, high] with low < high")
        self.ctrlrange = rng

    # ------------------------------------------------------------------ derived sizes
    @property
    def rvq_codebook_size(self) -> int:
        """Codes per residual stage (``rvq``)."""
        return round(self.codebook_size ** (1.0 / self.rvq_depth))

    @property
    def bits_per_chunk(self) -> float:
        """Information in one chunk's tokens, in bits (``num_tokens * log2(codebook_size)``; inf for ``vae``)."""
        if self.quantizer == "vae":
            return math.inf
        return self.num_tokens * math.log2(self.codebook_size)

    @property
    def is_discrete(self) -> bool:
        """Whether :meth:`VQACETokenizer.encode` returns integer token indices (all but ``vae``)."""
        return self.quantizer != "vae"

    # ------------------------------------------------------------------ presets
    @classmethod
    def paper(cls, **overrides: Any) -> VQACEConfig:
        """The paper's sizes (same as the defaults); ``overrides`` replace single fields."""
        return cls(**overrides)

    @classmethod
    def small(cls, **overrides: Any) -> VQACEConfig:
        """A CPU-sized model for tests and demos: 2 layers, d_model 32 (about 40k parameters)."""
        base: dict[str, Any] = dict(n_layers=2, n_heads=2, d_model=32, dim_feedforward=64, dropout=0.0,
                                    latent_dim=8, dead_code_steps=32)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def tiny(cls, **overrides: Any) -> VQACEConfig:
        """The smallest useful model, for tests: 1 layer, d_model 16, latent dim 4."""
        base: dict[str, Any] = dict(n_layers=1, n_heads=2, d_model=16, dim_feedforward=32, dropout=0.0,
                                    latent_dim=4, dead_code_steps=16)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def vae(cls, **overrides: Any) -> VQACEConfig:
        """The paper's continuous ablation (section 4.D): 5 latent tokens of dim 6, KL loss instead of VQ."""
        base: dict[str, Any] = dict(quantizer="vae", latent_dim=6)
        base.update(overrides)
        return cls(**base)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str = "VQACEConfig") -> VQACEConfig:
        """Build from a dict (e.g. a parsed ``config.json``); an unknown field raises :class:`InputError` naming it.

        Args:
            data: Field name -> value.
            where: Prefix of error messages (e.g. the path of the file the dict came from).
        """
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a JSON object of config fields, got {type(data).__name__}")
        reject_unknown_fields(cls, data, where, noun="config field", known_noun="known fields")
        if "format_version" in data and "position_scheme" not in data:
            # a config.json from before position_scheme existed: its weights were trained with the input scheme
            data = {**data, "position_scheme": "input"}
        try:
            return cls(**data)
        except InputError as exc:
            if where == "VQACEConfig":
                raise
            raise InputError(f"{where}: {exc}") from None
