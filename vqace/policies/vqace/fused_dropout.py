"""One-pass dropout for CPU training: a small C++ extension, built on first use, with a pure-torch fallback.

Dropout in eager PyTorch costs several passes over each activation: drawing the random numbers, turning them into
a float mask, multiplying, and in the backward multiplying again by the saved mask. On the paper-sized model at batch
256 these passes take about a quarter of a CPU training step (docs/results.md, "Tokenizer speed"). The kernels here
draw the mask *inside* the elementwise pass from a counter-based hash of (seed, element index), so a mask is never
stored: the backward recomputes it from the same seed. Three fused ops cover every dropout of a
post-norm transformer layer:

* ``dropout(x)``: ``x * keep`` (attention weights after the softmax); backward ``g * keep``.
* ``bias_dropout_add(y, b, x)``: ``(y + b) * keep + x`` in place into ``y`` (the two residual branches, with the
  bias of the linear before folded in); backward ``g * keep``, its column sums (the bias gradient) and ``g``.
* ``bias_relu_dropout(h, b)``: ``relu(h + b) * keep`` in place into ``h`` (the feed-forward hidden layer, with the
  bias of the first linear folded in so that linear is a bare ``mm``); backward ``g * (out > 0)``, which is exactly
  ``keep * relu'``, so nothing but the output (which the next linear saves anyway) is kept, and its column sums.

Folding the biases in saves a pass too: ``addmm`` first copies the bias into its output. Column sums (the bias
gradients) come out of the backward pass that already reads the gradient, summed over fixed blocks of rows, so
they do not depend on the thread count either.

As everywhere in :func:`~vqace.policies.vqace.layers.layer_forward`, ``keep`` is 0/1 and the inverted
dropout's ``1 / (1 - p)`` is folded into the next weight. An element is kept when its 32-bit hash is at least
``round(p * 2^32)``: the drop probability is ``p`` to 2^-32, and the masks do not depend on the thread count.
Each call draws its 64-bit seed from torch's default generator, so ``torch.manual_seed`` and the training
checkpoints' RNG state make runs reproducible and resumable as before.

Why our own kernel: PyTorch has no fused CPU dropout (``torch._fused_dropout`` is CUDA-only, ``native_dropout`` on
the CPU is ``bernoulli_`` + multiply), and ``torch.compile`` of the model ran 2.2x slower here. The extension is
compiled once per machine with ``torch.utils.cpp_extension.load_inline`` (about 25 s on two cores, cached
under ``TORCH_EXTENSIONS_DIR``, default ``~/.cache/torch_extensions``). Without a C++ compiler, on other devices or
dtypes, or with ``VQACE_FUSED_DROPOUT=0``, :func:`available` is False and the model uses its pure-torch dropout.
"""

from __future__ import annotations

import hashlib
import logging
import os
import platform
import threading

import torch
from torch import Tensor

logger = logging.getLogger(__name__)

_SOURCE = r"""
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <algorithm>
#include <cstdint>
#include <tuple>

namespace {

// "lowbias32" integer hash (C. Wellons), two rounds keyed by the two halves of the seed.
inline uint32_t mix(uint32_t x) {
  x ^= x >> 16; x *= 0x7feb352dU; x ^= x >> 15; x *= 0x846ca68bU; x ^= x >> 16;
  return x;
}

constexpr int64_t kGrain = 1 << 14;
constexpr int64_t kBlockRows = 64;  // column sums: fixed row blocks, so the result does not depend on threads

// key(i): whether element i is kept, for one (seed, threshold)
struct Key {
  uint32_t k0, k1, t;
  Key(int64_t seed, int64_t threshold)
      : k0(uint32_t(seed)), k1(uint32_t(uint64_t(seed) >> 32)), t(uint32_t(threshold)) {}
  bool operator()(uint32_t i) const { return mix(mix(i + k0) ^ k1) >= t; }
};

void check(const at::Tensor& t, const char* name) {
  TORCH_CHECK(t.device().is_cpu() && t.scalar_type() == at::kFloat && t.is_contiguous(),
              "vqace_fused: ", name, " must be a contiguous float32 CPU tensor");
  TORCH_CHECK(t.numel() <= (int64_t(1) << 32), "vqace_fused: ", name, " has more than 2^32 elements");
}

int64_t check_rows(const at::Tensor& t, const at::Tensor& bias, const char* name) {
  check(t, name);
  check(bias, "bias");
  TORCH_CHECK(t.dim() >= 1 && t.size(-1) == bias.numel(), "vqace_fused: ", name,
              "'s last dimension must match bias");
  return bias.numel() ? t.numel() / bias.numel() : 0;
}

// (where(pass(o), g, 0), its column sums over the last dimension), in one pass: the backward of a masked
// elementwise op whose mask is pass(o) for element o. The sums run over fixed blocks of kBlockRows rows.
template <typename Pass>
std::tuple<at::Tensor, at::Tensor> select_colsum(const at::Tensor& g, Pass pass) {
  TORCH_CHECK(g.dim() >= 1, "vqace_fused: g must have a last dimension");
  const int64_t cols = g.size(-1), rows = cols ? g.numel() / cols : 0;
  const int64_t blocks = (rows + kBlockRows - 1) / kBlockRows;
  at::Tensor out = at::empty_like(g);
  at::Tensor partial = at::zeros({std::max<int64_t>(blocks, 1), cols}, at::kFloat);
  const float* gp = g.data_ptr<float>();
  float* op = out.data_ptr<float>();
  float* pp = partial.data_ptr<float>();
  at::parallel_for(0, blocks, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t blk = b0; blk < b1; ++blk) {
      float* acc = pp + blk * cols;
      const int64_t r1 = std::min(rows, (blk + 1) * kBlockRows);
      for (int64_t r = blk * kBlockRows; r < r1; ++r) {
        for (int64_t c = 0; c < cols; ++c) {
          const int64_t o = r * cols + c;
          const float v = gp[o];  // read unconditionally, or the loop is not vectorised
          const float w = pass(o) ? v : 0.0f;
          op[o] = w;
          acc[c] += w;
        }
      }
    }
  });
  return {out, partial.sum(0)};
}

// y = x * keep
at::Tensor keep_mul(const at::Tensor& x, int64_t seed, int64_t threshold) {
  check(x, "x");
  at::Tensor y = at::empty_like(x);
  const float* xp = x.data_ptr<float>();
  float* yp = y.data_ptr<float>();
  const Key key(seed, threshold);
  at::parallel_for(0, x.numel(), kGrain, [&](int64_t b, int64_t e) {
    for (int64_t i = b; i < e; ++i) {
      const float v = xp[i];  // read unconditionally, or the loop is not vectorised
      yp[i] = key(uint32_t(i)) ? v : 0.0f;
    }
  });
  return y;
}

// (g * keep, column sums of g * keep): the backward of y = (h + bias) * keep (+ x)
std::tuple<at::Tensor, at::Tensor> keep_mul_colsum(const at::Tensor& g, int64_t seed, int64_t threshold) {
  check(g, "g");
  const Key key(seed, threshold);
  return select_colsum(g, [&](int64_t o) { return key(uint32_t(o)); });
}

// Runs f(o, c) for every element o = r * cols + c of a (rows, cols) tensor, rows split over threads; the inner
// loop over c is what the compiler vectorises.
template <typename F>
void for_each_row(int64_t rows, int64_t cols, F f) {
  at::parallel_for(0, rows, std::max<int64_t>(1, kGrain / std::max<int64_t>(cols, 1)), [&](int64_t b, int64_t e) {
    for (int64_t r = b; r < e; ++r)
      for (int64_t c = 0; c < cols; ++c) f(r * cols + c, c);
  });
}

// y = (y + bias) * keep + x, in place
at::Tensor bias_keep_add_(at::Tensor y, const at::Tensor& bias, const at::Tensor& x, int64_t seed,
                          int64_t threshold) {
  const int64_t rows = check_rows(y, bias, "y"), cols = bias.numel();
  check(x, "x");
  TORCH_CHECK(x.sizes() == y.sizes(), "vqace_fused: x and y must have the same shape");
  float* yp = y.data_ptr<float>();
  const float* bp = bias.data_ptr<float>();
  const float* xp = x.data_ptr<float>();
  const Key key(seed, threshold);
  for_each_row(rows, cols, [&](int64_t o, int64_t c) {
    const float v = yp[o] + bp[c];
    yp[o] = (key(uint32_t(o)) ? v : 0.0f) + xp[o];
  });
  return y;
}

// h = relu(h + bias) * keep, in place
at::Tensor bias_relu_keep_(at::Tensor h, const at::Tensor& bias, int64_t seed, int64_t threshold) {
  const int64_t rows = check_rows(h, bias, "h"), cols = bias.numel();
  float* hp = h.data_ptr<float>();
  const float* bp = bias.data_ptr<float>();
  const Key key(seed, threshold);
  for_each_row(rows, cols, [&](int64_t o, int64_t c) {
    const float v = std::max(hp[o] + bp[c], 0.0f);
    hp[o] = key(uint32_t(o)) ? v : 0.0f;
  });
  return h;
}

// (g * (out > 0), its column sums): the backward of out = relu(h + bias) * keep, from out alone
std::tuple<at::Tensor, at::Tensor> relu_grad_colsum(const at::Tensor& g, const at::Tensor& out) {
  check(g, "g");
  check(out, "out");
  TORCH_CHECK(g.sizes() == out.sizes(), "vqace_fused: g and out must have the same shape");
  const float* yp = out.data_ptr<float>();
  return select_colsum(g, [&](int64_t o) { return yp[o] > 0.0f; });
}

}  // namespace

TORCH_LIBRARY(vqace_fused, m) {
  m.def("keep_mul(Tensor x, int seed, int threshold) -> Tensor");
  m.def("keep_mul_colsum(Tensor g, int seed, int threshold) -> (Tensor, Tensor)");
  m.def("bias_keep_add_(Tensor(a!) y, Tensor bias, Tensor x, int seed, int threshold) -> Tensor(a!)");
  m.def("bias_relu_keep_(Tensor(a!) h, Tensor bias, int seed, int threshold) -> Tensor(a!)");
  m.def("relu_grad_colsum(Tensor g, Tensor out) -> (Tensor, Tensor)");
}

TORCH_LIBRARY_IMPL(vqace_fused, CPU, m) {
  m.impl("keep_mul", &keep_mul);
  m.impl("keep_mul_colsum", &keep_mul_colsum);
  m.impl("bias_keep_add_", &bias_keep_add_);
  m.impl("bias_relu_keep_", &bias_relu_keep_);
  m.impl("relu_grad_colsum", &relu_grad_colsum);
}
"""

_lock = threading.Lock()
_state: dict[str, object] = {}  # "ops": the loaded torch.ops namespace, or "error": why it is not available


def _cpu_tag() -> str:
    """A short hash of this CPU's feature flags: the build uses -march=native, so a cache directory shared by
    machines with different CPUs must not hand one of them the other's binary."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "")
    except OSError:
        flags = ""
    return hashlib.sha1((platform.machine() + flags).encode()).hexdigest()[:8]


def _build():
    cpp_logger = logging.getLogger("torch.utils.cpp_extension")
    level = cpp_logger.level
    cpp_logger.setLevel(logging.ERROR)  # it warns that there is no CUDA, which does not matter here
    try:
        return _load()
    finally:
        cpp_logger.setLevel(level)


def _load():
    from torch.utils import cpp_extension

    logger.info("vqace: compiling the fused CPU dropout kernels (once per machine, about 25 s)")
    # at::parallel_for is OpenMP in a header, hence -fopenmp; the extension then shares torch's own libgomp
    # (already loaded under the same soname), so there is one thread pool.
    path = os.environ.get("PATH", "")
    try:  # torch looks for `ninja` on PATH; the pinned pip package puts it next to the venv's python
        import ninja

        os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + path
    except ImportError:
        pass
    try:
        cpp_extension.load_inline(
            name=f"vqace_fused_dropout_v1_{_cpu_tag()}", cpp_sources=[_SOURCE], is_python_module=False,
            extra_cflags=["-O3", "-march=native", "-fopenmp"], extra_ldflags=["-fopenmp"], verbose=False)
    finally:
        os.environ["PATH"] = path
    return torch.ops.vqace_fused


def _first_error_line(err: Exception) -> str:
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    hints = ("error:", "not found", "no such file", "fatal")  # the compiler's own complaint, not ninja's summary
    line = next((x for x in lines if any(h in x.lower() for h in hints)), lines[-1] if lines else "")
    return f"{type(err).__name__}: {line[:200]}"


def available() -> bool:
    """Whether the fused kernels are usable (builds them on the first call; False, once, if that fails)."""
    if "ops" in _state:
        return True
    if "error" in _state:
        return False
    with _lock:
        if not _state:
            if os.environ.get("VQACE_FUSED_DROPOUT", "1").strip().lower() in ("0", "false", "no", "off"):
                _state["error"] = "disabled by VQACE_FUSED_DROPOUT"
            else:
                try:
                    _state["ops"] = _build()
                except Exception as err:  # no compiler, no headers, ...: the pure-torch dropout still works
                    _state["error"] = _first_error_line(err)
                    logger.warning("vqace: fused dropout kernels unavailable (%s); using the pure-torch dropout",
                                   _state["error"])
    return "ops" in _state


def usable(x: Tensor) -> bool:
    """Whether the fused ops apply to ``x`` (a float32 CPU tensor, kernels built)."""
    return x.device.type == "cpu" and x.dtype == torch.float32 and available()


def _threshold(p: float) -> int:
    if not 0.0 <= p < 1.0:
        raise ValueError(f"dropout probability must be in [0, 1), got {p}")
    return min(round(p * 2.0**32), 2**32 - 1)


def _seed() -> int:
    """A 64-bit seed from torch's default generator (so manual_seed and saved RNG states govern the masks)."""
    return int(torch.empty((), dtype=torch.int64).random_())


def _ops():
    return _state["ops"]


class _Dropout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, seed: int, threshold: int) -> Tensor:
        ctx.seed, ctx.threshold = seed, threshold
        return _ops().keep_mul(x.contiguous(), seed, threshold)

    @staticmethod
    def backward(ctx, g: Tensor):
        return _ops().keep_mul(g.contiguous(), ctx.seed, ctx.threshold), None, None


class _BiasDropoutAdd(torch.autograd.Function):
    @staticmethod
    def forward(ctx, y: Tensor, bias: Tensor, x: Tensor, seed: int, threshold: int) -> Tensor:
        ctx.seed, ctx.threshold = seed, threshold
        ctx.mark_dirty(y)
        return _ops().bias_keep_add_(y, bias.contiguous(), x.contiguous(), seed, threshold)

    @staticmethod
    def backward(ctx, g: Tensor):
        gy, gb = _ops().keep_mul_colsum(g.contiguous(), ctx.seed, ctx.threshold)
        return gy, gb, g, None, None


class _BiasReluDropout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, h: Tensor, bias: Tensor, seed: int, threshold: int) -> Tensor:
        ctx.mark_dirty(h)
        out = _ops().bias_relu_keep_(h, bias.contiguous(), seed, threshold)
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx, g: Tensor):
        (out,) = ctx.saved_tensors
        gh, gb = _ops().relu_grad_colsum(g.contiguous(), out)  # keep * relu'(h + b) == (out > 0)
        return gh, gb, None, None


def dropout(x: Tensor, p: float, seed: int | None = None) -> Tensor:
    """``x * keep`` with P(keep = 0) = p (no 1/(1-p) rescaling). Needs :func:`usable`."""
    return _Dropout.apply(x, _seed() if seed is None else seed, _threshold(p))


def bias_dropout_add(y: Tensor, bias: Tensor, x: Tensor, p: float, seed: int | None = None) -> Tensor:
    """``(y + bias) * keep + x``, written into ``y`` (a fresh ``mm`` output whose value no backward needs)."""
    return _BiasDropoutAdd.apply(y.contiguous(), bias, x, _seed() if seed is None else seed, _threshold(p))


def bias_relu_dropout(h: Tensor, bias: Tensor, p: float, seed: int | None = None) -> Tensor:
    """``relu(h + bias) * keep``, written into ``h`` (a fresh contiguous tensor, e.g. an ``mm`` output)."""
    return _BiasReluDropout.apply(h.contiguous(), bias, _seed() if seed is None else seed, _threshold(p))


def keep_mask(shape: tuple[int, ...], p: float, seed: int) -> Tensor:
    """The 0/1 float mask the fused ops use for ``seed`` (for tests and inspection)."""
    return _ops().keep_mul(torch.ones(shape), seed, _threshold(p))


def report() -> bool:
    """Build the kernels now (``make`` does this after installing) and print whether they are available."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ok = available()
    print("vqace fused dropout kernels:", "available" if ok else f"unavailable ({_state.get('error')}), "
          "training uses the pure-torch dropout")
    return ok
