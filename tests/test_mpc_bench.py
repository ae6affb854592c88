"""bench/mpc.py prints one JSON line with the issue's figures (tiny settings)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "mpc.py"


@pytest.mark.slow  # a 1-s horizon of ball rolling physics even at N = 2: about 10-30 s here
def test_bench_prints_the_figures(capsys):
    spec = importlib.util.spec_from_file_location("bench_mpc", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--samples", "2", "--iterations", "1", "--warmup", "0"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("iteration_ms_spline_n2", "iteration_ms_latent_n2", "rollout_ms_n2", "iteration_ratio_spline",
                "iteration_ratio_latent", "latent_vs_spline"):
        assert out[key] > 0, key
