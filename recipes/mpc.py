"""Run a sampling MPC planner on a task for a few seeds and report its cost against holding still.

    python recipes/mpc.py --task ball_rolling --planner spline --samples 16 --seconds 4 --seeds 0 1 2
    python recipes/mpc.py --task ball_rolling --planner latent --tokenizer outputs/tokenizer/model --samples 40
    python recipes/mpc.py --task object_picking --planner vae --tokenizer outputs/vae/model --compute-penalty 1
    python recipes/mpc.py ... --video outputs/mpc.mp4 --set sigma=0.2 --set num_knots=6

Planners: ``spline`` (MuJoCo MPC's predictive sampling, the baseline), ``latent`` (the paper's latent sampling over
a VQ-ACE tokenizer, default ``vqace.policies.vqace.REFERENCE``), ``latent-unconditional`` (the same over an
unconditional tokenizer, default ``REFERENCE_UNCONDITIONAL``), ``vae`` (continuous latents explored as splines,
default ``REFERENCE_VAE``). Settings come from ``recipes/mpc.yaml`` (``--config`` another file: a section per planner,
then ``TASK/PLANNER`` sections on top), then the flags.

Each seed runs one episode of ``--seconds`` on ``make_env(task, seed=seed, emit_state=True)`` through TorchRL's
``env.rollout(policy=planner)``, then the same episode with every actuator held at its initial target (``hold``).
An episode that terminates early (ball dropped) keeps its last step's cost and metric until ``--seconds`` in every
mean; ``mean_cost_drop_charged`` charges each missed step at least the hold episode's cost at that step instead
(``drop_charged``). The last line printed is one JSON object: task, planner, samples, seconds, seeds, mean_cost, hold_cost,
task_metric (ball_rolling: orientation error to the reference, rad; object_picking: pinch point-object distance,
m), hold_task_metric, success_rate (episodes that did not terminate and succeeded: ball_rolling at the last step,
object_picking at least one trial won), hold_success_rate,
planning_ms (mean wall time of one planning iteration) and per-seed values.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torchrl.envs import InitTracker, TransformedEnv
from tqdm import tqdm

from vqace import keys as K
from vqace.cli import main_wrapper, parse_overrides, read_yaml_mapping
from vqace.envs import make_env
from vqace.errors import CompatibilityError, InputError
from vqace.policies.mpc import LatentSampling, LatentSamplingConfig, PredictiveSampling, PredictiveSamplingConfig

PROG = "mpc"
DEFAULTS_FILE = Path(__file__).with_suffix(".yaml")
PLANNERS = {  # name -> (config class, shipped default tokenizer)
    "spline": (PredictiveSamplingConfig, None),
    "latent": (LatentSamplingConfig, "REFERENCE"),
    "latent-unconditional": (LatentSamplingConfig, "REFERENCE_UNCONDITIONAL"),
    "vae": (LatentSamplingConfig, "REFERENCE_VAE"),
}
#: task -> (what task_metric measures, function of the env's current physics -> (N,)), read after every step.
METRICS = {
    "ball_rolling": ("orientation error to the reference (rad)",
                     lambda env: env.orientation_error(env.physics(), env.goal)),
    "object_picking": ("pinch point-object distance (m)",
                       lambda env: np.linalg.norm(env.residuals(env.physics(), env.goal)["reach"], axis=-1)),
}
#: task -> when an episode counts as a success (besides not terminating): "final" (success at its last step) or
#: "count" (at least one trial won: tasks that re-randomise the goal after a success).
SUCCESS_RULES = {"ball_rolling": "final", "object_picking": "count", "cube_reorientation": "count"}


def parse_args(argv):
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--task", required=True)
    p.add_argument("--planner", required=True, choices=sorted(PLANNERS))
    p.add_argument("--samples", type=int, default=40, help="N, candidates per iteration")
    p.add_argument("--seconds", type=float, default=5.0, help="episode length (s)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--tokenizer", help="tokenizer folder or hub id (latent planners)")
    p.add_argument("--compute-penalty", type=float, help="R: the env advances max(1, round(R t_plan / dt)) steps "
                                                          "per iteration (default: one iteration per step)")
    p.add_argument("--horizon", type=float, help="planning horizon (s)")
    p.add_argument("--planning-timestep", type=float, help="physics timestep of the planning model (s)")
    p.add_argument("--config", type=Path, default=DEFAULTS_FILE, help="YAML of planner settings")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one planner config field (value parsed as YAML)")
    p.add_argument("--video", type=Path, help="write the first seed's episode as MP4")
    p.add_argument("--dataset", type=Path, help="write the planner's episodes as a LeRobot dataset (a new folder)")
    p.add_argument("--no-hold", action="store_true", help="skip the hold baseline")
    p.add_argument("--nthread", type=int, help="rollout threads of the planner")
    return p.parse_args(argv)


def planner_config(args):
    cls, _ = PLANNERS[args.planner]
    sections = read_yaml_mapping(args.config, "planner sections")
    fields = dict(sections.get(args.planner) or {})
    fields.update(sections.get(f"{args.task}/{args.planner}") or {})  # a task's own settings of that planner
    fields.update(parse_overrides(args.overrides))
    fields.update(task=args.task, num_samples=args.samples)
    for flag, name in (("horizon", "horizon"), ("planning_timestep", "planning_timestep"),
                       ("compute_penalty", "compute_penalty"), ("nthread", "nthread")):
        if getattr(args, flag) is not None:
            fields[name] = getattr(args, flag)
    if cls is LatentSamplingConfig and args.tokenizer:
        fields["tokenizer"] = args.tokenizer
    return cls.from_dict(fields, where=f"{args.config} [{args.planner}]")


def build_planner(args, config):
    cls, default = PLANNERS[args.planner]
    if cls is PredictiveSamplingConfig:
        if args.tokenizer:
            raise InputError("--tokenizer: the spline planner uses no tokenizer")
        return PredictiveSampling(config)
    planner = LatentSampling(config, default_tokenizer=default)
    tc = planner.tokenizer.config
    name = config.tokenizer or f"vqace.policies.vqace.{default}"
    if args.planner == "vae" and tc.is_discrete:
        raise CompatibilityError(f"tokenizer {name}: the vae planner needs a VAE tokenizer, got quantizer "
                                 f"{tc.quantizer!r}")
    if args.planner != "vae" and not tc.is_discrete:
        raise CompatibilityError(f"tokenizer {name}: a VAE tokenizer runs with --planner vae")
    if args.planner == "latent-unconditional" and tc.conditional:
        raise CompatibilityError(f"tokenizer {name}: --planner latent-unconditional needs an unconditional tokenizer")
    return planner


def padded(values: np.ndarray, steps: int) -> np.ndarray:
    """Per-step values of an episode that may have ended early, the last one held until ``steps``."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if len(values) >= steps:
        return values[:steps]
    return np.concatenate([values, np.full(steps - len(values), values[-1])])


def episode_env(task: str, seed: int, steps: int, control_hz: float):
    """The env of one episode: ``task`` from the reset draw of ``seed``, ``steps`` long, emitting its state."""
    return TransformedEnv(make_env(task, num_envs=1, seed=seed, emit_state=True, max_episode_steps=steps,
                                   control_hz=control_hz), InitTracker())


def run_episode(env, policy, steps: int, bar, metric=None, frames: list | None = None):
    """One episode through TorchRL's ``env.rollout``; returns the rollout and the per-step task metric."""
    values = []

    def callback(e, td):
        bar.update(1)
        if metric is not None:
            values.append(float(np.asarray(metric(e.base_env))[0]))
        if frames is not None:
            frames.append(e.base_env.render(0))

    td = env.reset()
    if frames is not None:
        frames.append(env.base_env.render(0))
    td = env.rollout(steps, policy=policy, tensordict=td, auto_reset=False, break_when_any_done=True,
                     callback=callback)
    return td, values


def drop_charged(cost_steps, hold_steps, steps: int) -> float:
    """Mean cost of an episode over ``steps`` where every step after an early end costs at least what holding still
    costs at that step: ``max(last step's cost, hold's cost)``. Unlike the padding (the issue's rule), this never
    scores a drop below the hold episode over the steps it missed (docs/mpc.md, "Dropped episodes")."""
    cost = np.asarray(cost_steps, dtype=np.float64).reshape(-1)[:steps]
    hold = padded(hold_steps, steps)
    if len(cost) == steps:
        return float(cost.mean())
    rest = np.maximum(cost[-1], hold[len(cost):])
    return float(np.concatenate([cost, rest]).mean())


def summarise(td, steps: int, metric_values: list[float], rule: str = "final") -> dict:
    nxt = td["next"]
    raw = nxt[K.COST][0].reshape(-1).numpy()
    cost = padded(raw, steps)
    out = {"cost": float(cost.mean()), "steps_run": int(nxt[K.COST].shape[1]),
           "cost_steps": [float(f"{c:.7g}") for c in raw]}  # per step (7 digits), for other scorings
    if metric_values:
        out["task_metric"] = float(padded(np.array(metric_values), steps).mean())
    terminated = bool(nxt[K.TERMINATED].any())
    success = nxt[K.SUCCESS][0].reshape(-1).numpy()
    out["terminated"] = terminated
    out["success_fraction"] = float(padded(success & ~terminated, steps).mean())
    if rule == "count":  # the task re-randomises after a success: one won trial is a success
        won = bool(nxt[K.SUCCESS_COUNT][0, -1].item() > 0)
    else:  # the task holds a state: it must hold at the end
        won = bool(success[-1])
    out["success"] = won and not terminated
    return out


class HoldPolicy:
    """Every actuator held at the target the env was reset with (read from ``sim_state``'s ctrl columns)."""

    def __init__(self, ctrl_columns: np.ndarray) -> None:
        self.columns = torch.as_tensor(ctrl_columns)
        self.held = None

    def __call__(self, td):
        if self.held is None:
            self.held = td[K.SIM_STATE][:, self.columns].to(td[K.GOAL].dtype)
        return td.set(K.ACTION, self.held.clone())


class EpisodeDataset:
    """The planner's executed episodes as a LeRobot dataset: ``observation.state`` (the actuated joints' positions,
    hand then wrist / arm), ``action`` (nu), ``cost`` (2: the env's cost of the step and the cost the planner
    predicted for its plan) and, for the latent planners, ``mpc.tokens`` (m) or
    ``mpc.latents`` (m * D). Written under ``<root>.partial`` and renamed when complete."""

    def __init__(self, root: Path, task: str, planner, fps: float) -> None:
        from vqace.data._lerobot import lerobot_dataset_cls

        self.root = Path(root)
        if self.root.exists():
            raise InputError(f"{self.root}: a dataset folder must not exist before it is written")
        self.tmp = self.root.with_name(self.root.name + ".partial")
        if self.tmp.exists():
            raise InputError(f"{self.tmp}: left over from an interrupted run; remove it")
        env = planner.env
        names = [env.model.actuator(i).name for i in range(env.nu)]
        self.features = {
            K.STATE: {"dtype": "float32", "shape": (env.nu,), "names": names},
            K.ACTION: {"dtype": "float32", "shape": (env.nu,), "names": names},
            # two columns: a (1,) feature is a scalar column, which lerobot 0.4.4 cannot write with numpy 2
            K.COST: {"dtype": "float32", "shape": (2,), "names": ["cost", "planned_cost"]},
        }
        self.token_key = None
        if isinstance(planner, LatentSampling):
            if planner.discrete:
                self.token_key, shape, dtype = K.MPC_TOKENS, (planner.num_tokens,), "int64"
            else:
                self.token_key = K.MPC_LATENTS
                shape, dtype = (planner.num_tokens * planner.tokenizer.config.latent_dim,), "float32"
            self.features[".".join(self.token_key)] = {"dtype": dtype, "shape": shape, "names": None}
        self.task, self.fps, self.frames, self.episodes = task, int(round(fps)), 0, 0
        self.ds = lerobot_dataset_cls().create(repo_id=f"local/mpc_{task}", fps=self.fps, root=self.tmp,
                                               features=self.features, use_videos=False)

    def add_episode(self, td, label: str) -> None:
        from vqace.data._lerobot import skip_image_embedding_without_images

        state = td[K.HAND_QPOS][0]
        if K.ARM_QPOS in td.keys():
            state = torch.cat([state, td[K.ARM_QPOS][0]], dim=-1)
        action = td[K.ACTION][0]
        cost = torch.cat([td["next", K.COST][0], td[K.MPC_COST][0]], dim=-1)  # (T, 2)
        tokens = None if self.token_key is None else td[self.token_key][0].reshape(state.shape[0], -1)
        for t in range(state.shape[0]):
            frame = {K.STATE: state[t].float().numpy(), K.ACTION: action[t].float().numpy(),
                     K.COST: cost[t].float().numpy(), K.TASK: label}
            if tokens is not None:
                frame[".".join(self.token_key)] = tokens[t].numpy()
            self.ds.add_frame(frame)
        with skip_image_embedding_without_images(self.features):
            self.ds.save_episode()
        self.frames += state.shape[0]
        self.episodes += 1

    def close(self, record: dict) -> Path:
        from vqace.hand import joints as J

        self.ds.finalize()
        meta = J.compat_record(self.fps)
        meta.update(record, total_episodes=self.episodes, total_frames=self.frames)
        (self.tmp / K.COMPAT_FILE).write_text(json.dumps(meta, indent=2) + "\n")
        self.tmp.rename(self.root)
        return self.root

    def abort(self) -> None:
        import shutil

        try:
            self.ds.finalize()
        except Exception:  # noqa: BLE001 - best effort on a failing path
            pass
        shutil.rmtree(self.tmp, ignore_errors=True)


@main_wrapper(PROG)
def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    config = planner_config(args)
    planner = build_planner(args, config)
    steps = int(round(args.seconds * config.control_hz))
    if steps < 1:
        raise InputError(f"--seconds: {args.seconds} s is shorter than one control step")
    metric_name, metric = METRICS.get(args.task, ("none", None))
    if metric is not None:
        try:
            metric(planner.env)
        except (AttributeError, KeyError) as exc:  # an env version without the quantity: report none
            metric_name, metric = f"unavailable ({exc})", None
    runs = {"planner": [], "hold": []}
    total = steps * len(args.seeds) * (1 if args.no_hold else 2)
    frames = [] if args.video else None
    dataset = EpisodeDataset(args.dataset, args.task, planner, config.control_hz) if args.dataset else None
    ms = []
    t0 = time.perf_counter()
    try:
        run_all(args, planner, config, steps, metric, runs, frames, ms, dataset, total)
    except BaseException:
        if dataset is not None:
            dataset.abort()
        raise
    planner.close()
    if dataset is not None:
        dataset.close({"planner": args.planner, "samples": args.samples, "seeds": args.seeds,
                       "config": config.to_dict()})
    if frames:
        from vqace.envs.render import write_video

        write_video(frames, args.video, fps=config.control_hz)
    _report(args, config, planner, runs, ms, metric_name, t0)
    return 0


def run_all(args, planner, config, steps, metric, runs, frames, ms, dataset, total) -> None:
    rule = SUCCESS_RULES.get(args.task, "final")
    with tqdm(total=total, desc=f"{args.task} {args.planner} N={args.samples}", unit="step") as bar:
        for i, seed in enumerate(args.seeds):
            env = episode_env(args.task, seed, steps, config.control_hz)
            planner.reset_plans()
            planner.rng = np.random.default_rng(seed)
            td, values = run_episode(env, planner, steps, bar, metric, frames if i == 0 else None)
            replanned = td[K.MPC_REPLANNED].reshape(-1).numpy()
            ms.extend(td[K.MPC_PLANNING_MS].reshape(-1).numpy()[replanned].tolist())
            runs["planner"].append(dict(seed=seed, **summarise(td, steps, values, rule)))
            if dataset is not None:
                dataset.add_episode(td, f"{args.task} {args.planner} seed {seed}")
            if not args.no_hold:
                env.set_seed(seed)  # the same reset draw as the planner's episode
                held = HoldPolicy(planner.env.ctrl_columns)
                td, values = run_episode(env, held, steps, bar, metric)
                runs["hold"].append(dict(seed=seed, **summarise(td, steps, values, rule)))
                run = runs["planner"][-1]
                run["cost_drop_charged"] = drop_charged(run["cost_steps"], runs["hold"][-1]["cost_steps"], steps)
            env.close()


def _report(args, config, planner, runs, ms, metric_name, t0) -> None:
    def mean(rows, key):
        vals = [r[key] for r in rows if key in r]
        return float(np.mean(vals)) if vals else None

    result = {
        "task": args.task, "planner": args.planner, "samples": args.samples, "seconds": args.seconds,
        "seeds": args.seeds, "mean_cost": mean(runs["planner"], "cost"), "hold_cost": mean(runs["hold"], "cost"),
        "mean_cost_drop_charged": mean(runs["planner"], "cost_drop_charged"),
        "task_metric": mean(runs["planner"], "task_metric"), "hold_task_metric": mean(runs["hold"], "task_metric"),
        "task_metric_name": metric_name,
        "success_rate": mean(runs["planner"], "success"), "hold_success_rate": mean(runs["hold"], "success"),
        "planning_ms": float(np.mean(ms)) if ms else None, "compute_penalty": config.compute_penalty,
        "planning_timestep": config.planning_timestep,
        "tokenizer": (config.tokenizer or f"vqace.policies.vqace.{PLANNERS[args.planner][1]}")
        if isinstance(planner, LatentSampling) else None,
        "config": config.to_dict(), "wall_s": round(time.perf_counter() - t0, 1),
        "per_seed": {k: [{f: v for f, v in r.items() if f != "cost_steps"} for r in rs] for k, rs in runs.items()},
    }
    if result["hold_cost"]:
        result["cost_vs_hold"] = result["mean_cost"] / result["hold_cost"]
    if args.video:
        result["video"] = str(args.video)
    if args.dataset:
        result["dataset"] = str(args.dataset)
    print(json.dumps(result))


if __name__ == "__main__":
    sys.exit(main())
