"""ONNX export of the decoder (full and one-token short variant), checked against PyTorch with onnxruntime."""

from __future__ import annotations

import pytest
import torch

from vqace.policies.vqace import VQACEConfig, VQACETokenizer

onnx = pytest.importorskip("onnx", reason="onnx not installed (pip install vqace[onnx])")
ort = pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install vqace[onnx])")

from vqace.policies.vqace.onnx_export import check_onnx_decoder, export_decoder  # noqa: E402


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module", params=["input", "every_layer"])
def tok(request) -> VQACETokenizer:
    torch.manual_seed(0)
    stats = {"min": torch.zeros(11), "max": torch.linspace(0.5, 2.0, 11)}
    return VQACETokenizer(VQACEConfig.small(position_scheme=request.param), stats=stats).eval()


def test_full_decoder_export(tok, tmp_path):
    path = export_decoder(tok, tmp_path / "decoder.onnx")
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    ins = {i.name: i for i in sess.get_inputs()}
    assert list(ins) == ["indices", "q"] and ins["indices"].type == "tensor(int64)"
    assert isinstance(ins["indices"].shape[0], str) and ins["indices"].shape[1] == 5  # dynamic batch
    assert check_onnx_decoder(tok, path, batch_sizes=(1, 4, 33)) < 1e-4
    idx = torch.tensor([[0, 1, 2, 3, 0], [3, 3, 3, 3, 3]])
    q = torch.rand(2, 11)
    (out,) = sess.run(["actions"], {"indices": idx.numpy(), "q": q.numpy()})
    assert out.shape == (2, 50, 11)
    assert abs(out - tok.decode(q, idx).numpy()).max() < 1e-4


def test_short_decoder_export(tok, tmp_path):
    path = export_decoder(tok, tmp_path / "short.onnx", short=True)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["index", "q"]
    index, q = torch.tensor([2, 0, 3]), torch.rand(3, 11)
    (out,) = sess.run(["actions"], {"index": index.numpy(), "q": q.numpy()})
    assert out.shape == (3, 10, 11)
    assert abs(out - tok.decode_short(q, index).numpy()).max() < 1e-4


def test_per_token_codebook_decoder_export(tmp_path):
    torch.manual_seed(2)
    m = VQACETokenizer(VQACEConfig.small(codebook_per_token=True)).eval()
    path = export_decoder(m, tmp_path / "decoder.onnx")
    assert check_onnx_decoder(m, path, batch_sizes=(1, 7)) < 1e-4


def test_vae_has_no_token_decoder(tmp_path):
    vae = VQACETokenizer(VQACEConfig.small(quantizer="vae"))
    with pytest.raises(ValueError, match="VAE"):
        export_decoder(vae, tmp_path / "x.onnx")
