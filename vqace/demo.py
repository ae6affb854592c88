"""``make demo`` (``python -m vqace.demo``): the whole pipeline on generated sample data, stage by stage.

Stage 1 (:func:`convert_stage`): write 8 synthetic 30 s glove recordings (BVH, Rokoko Studio naming; a stand-in
for real recordings, calibrated to the motion statistics of real manipulation, see :mod:`vqace.data.synthetic`)
under ``<out>/recordings`` and convert them with ``vqace-convert-glove``'s code path into the LeRobot dataset
``<out>/dataset`` (8 episodes, so later stages can split by episode). Later stages take the dataset path it returns.

Stage 2 (:func:`tokenizer_stage`, through :func:`train_stage`): train the tokenizer's ``small`` preset on that
dataset (episode split, a few minutes on a CPU) into ``<out>/tokenizer`` and print its validation L1 next to the
"hold q_t" baseline. :data:`DEFAULT_DATASET` (the stage 1 dataset) is the default of the tokenizer recipes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from vqace.cli import main_wrapper

DEMO_ROOT = Path("outputs/demo")
#: The demo's dataset: the default dataset of the tokenizer recipes (``recipes/train_tokenizer.py`` makes it if
#: missing, with :func:`convert_stage`).
DEFAULT_DATASET = "outputs/demo/dataset"
N_RECORDINGS = 8
SECONDS = 30.0
RECORDING_FPS = 60.0
DATASET_FPS = 50


def make_recordings(folder: str | Path, n: int = N_RECORDINGS, seconds: float = SECONDS) -> list[Path]:
    """Write ``n`` synthetic recordings ``sample_00.bvh`` ... (seeds 0 .. n-1) into ``folder``; returns their paths."""
    from tqdm.auto import tqdm

    from vqace.data.synthetic import write_synthetic_bvh

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in tqdm(range(n), desc="synthetic recordings", unit="file", leave=False):
        paths.append(write_synthetic_bvh(folder / f"sample_{i:02d}.bvh", seconds=seconds, fps=RECORDING_FPS, seed=i))
    return paths


def convert_stage(
    out_root: str | Path = DEMO_ROOT, *, n_recordings: int = N_RECORDINGS, seconds: float = SECONDS
) -> Path:
    """Stage 1: generate the sample recordings and convert them into ``<out_root>/dataset``.

    A previous demo dataset is replaced. Prints the converter's summary.

    Returns:
        The dataset folder.
    """
    from vqace.data.convert import ConvertOptions, convert

    out_root = Path(out_root)
    recordings = make_recordings(out_root / "recordings", n_recordings, seconds)
    dataset = out_root / "dataset"
    summary = convert(recordings, dataset, ConvertOptions(fps=DATASET_FPS, overwrite=True), progress=True)
    print("\n".join(summary.lines()))
    return dataset


def train_stage(dataset_root: str | Path, out_dir: str | Path, *,
                progress: Callable[[int, dict], None] | None = None, **overrides: Any) -> dict[str, Any]:  # fmt: skip
    """The demo's training stage: the small preset on ``dataset_root``; returns the run's summary.

    Args:
        dataset_root: LeRobot dataset written by the conversion stage.
        out_dir: run folder (the model lands in ``out_dir/model``).
        progress: called after every step with (step, train metrics), e.g. to drive a tqdm bar.
        **overrides: :class:`~vqace.policies.vqace.training.TrainConfig` fields (e.g. ``steps=300``).

    Returns:
        {"val_l1", "hold_l1", "val_max_err", "perplexity", "usage", "distinct_sequences", "steps", "seconds",
        "data_frac", "split", "model_dir"}: validation L1 of the tokenizer next to the "hold q_t" baseline (predict
        no motion).
    """
    from vqace.policies.vqace.training import TrainConfig, train

    cfg = TrainConfig(**{"dataset": str(dataset_root), "output_dir": str(out_dir), "preset": "small", **overrides})
    return train(cfg, progress=progress).summary()


def tokenizer_stage(dataset: str | Path, out_root: str | Path = DEMO_ROOT, **overrides) -> dict:
    """Stage 2: train the small tokenizer preset on ``dataset`` into ``<out_root>/tokenizer``; returns its summary.

    Args:
        dataset: the LeRobot dataset of stage 1.
        out_root: the demo folder.
        **overrides: :class:`vqace.policies.vqace.training.TrainConfig` fields (e.g. ``steps=200``).
    """
    from tqdm.auto import tqdm

    from vqace.policies.vqace.training import PRESETS

    out_dir = Path(out_root) / "tokenizer"
    if out_dir.exists():  # a fresh run each time (the training recipe would otherwise refuse or resume)
        import shutil

        shutil.rmtree(out_dir)
    total = overrides.get("steps", PRESETS["small"]["steps"])
    with tqdm(total=total, desc="training tokenizer (small preset)", unit="step", mininterval=0.5) as bar:

        def progress(step: int, metrics: dict) -> None:
            bar.update(step - bar.n)
            if "loss" in metrics:
                bar.set_postfix(loss=f"{metrics['loss']:.4f}", refresh=False)

        return train_stage(dataset, out_dir, progress=progress, **overrides)


@main_wrapper("vqace.demo")
def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vqace.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEMO_ROOT, help="demo output folder (default: %(default)s)")
    p.add_argument("--recordings", type=int, default=N_RECORDINGS, help="number of sample recordings (episodes)")
    p.add_argument("--seconds", type=float, default=SECONDS, help="length of each sample recording, seconds")
    p.add_argument("--steps", type=int, default=None, help="tokenizer training steps (default: the small preset's)")
    p.add_argument("--skip-training", action="store_true", help="stop after the conversion stage")
    p.add_argument("-v", "--verbose", action="store_true", help="log what each stage does")
    args = p.parse_args(argv)
    from vqace.data.convert import quiet_logs

    quiet_logs(args.verbose)
    start = time.perf_counter()
    dataset = convert_stage(args.out, n_recordings=args.recordings, seconds=args.seconds)
    print(f"demo stage 1 done in {time.perf_counter() - start:.0f} s: LeRobot dataset at {dataset}")
    print(f"  load it with: LeRobotDataset('local/{dataset.name}', root='{dataset}')")
    if args.skip_training:
        return 0
    start = time.perf_counter()
    overrides = {} if args.steps is None else {"steps": args.steps}
    s = tokenizer_stage(dataset, args.out, **overrides)
    print(f"demo stage 2 done in {time.perf_counter() - start:.0f} s ({s['steps']} steps): "
          f"tokenizer at {s['model_dir']}")
    print(f"  validation L1 {s['val_l1']:.4f} rad  vs  hold q_t (predict no motion) {s['hold_l1']:.4f} rad"
          f"  [held-out episodes {s['split']['val']}]")
    if s.get("distinct_sequences") is not None:
        print(f"  the validation chunks use {s['distinct_sequences']} distinct 5-token sequences (of 1024)")
    print(f"  load it with: VQACETokenizer.from_pretrained('{s['model_dir']}')")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
