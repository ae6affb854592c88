"""Motion statistics of LeRobot hand datasets: how far (1 s) and how fast the 11 actuated joints move.

    .venv/bin/python bench/motion_stats.py outputs/demo/dataset [outputs/glove ...]

Prints one JSON line per dataset: ``disp_1s`` = mean |q(t + 1 s) - q(t)| (rad) and ``speed`` = mean |dq/dt| (rad/s)
over every frame and joint of ``observation.state`` (actuator space, the dataset's fps), pooled over episodes
without crossing one (:func:`vqace.data.synthetic.pooled_motion_stats`). The synthetic generator is calibrated
to real manipulation with these (docs/data.md, "Synthetic recordings").
"""

from __future__ import annotations

import argparse
import json
import sys

from vqace.data.synthetic import pooled_motion_stats
from vqace.policies.vqace.data import load_frames


def dataset_motion_stats(dataset: str) -> dict:
    """:func:`~vqace.data.synthetic.pooled_motion_stats` of a LeRobot dataset's ``observation.state``."""
    table = load_frames(dataset)
    q = table.state.double().numpy()
    eps = [q[table.ep_from[e] : table.ep_to[e]] for e in table.episodes]
    return {"dataset": str(dataset), "fps": table.fps,
            **{k: round(v, 4) if isinstance(v, float) else v for k, v in pooled_motion_stats(eps, table.fps).items()}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("datasets", nargs="+", help="LeRobot dataset roots (or hub repo ids)")
    args = p.parse_args(argv)
    for d in args.datasets:
        print(json.dumps(dataset_motion_stats(d)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
