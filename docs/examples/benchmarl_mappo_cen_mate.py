"""MAPPO + Cen-MATE in BenchMARL on rware-tiny-2ag, with our task package and MATE as a plug-in.

BenchMARL's own MAPPO (MappoConfig) and MLP models; the task is `MateTask.RWARE_TINY_2AG` with a
Cen-MATE task embedding, so the policy and the centralised critic read [observation, task
embedding] (the embedding computed without gradients), and `MateLossCallback` trains the encoder
and decoder with `mate_loss` (MATE's own Adam) on every collected batch. Needs the BenchMARL
overlay (README, "BenchMARL"):

    PYTHONPATH=.venv/benchmarl-overlay .venv/bin/python docs/examples/benchmarl_mappo_cen_mate.py --iters 200
"""

from __future__ import annotations

import argparse
import tempfile
from typing import Any

import torch
from benchmarl.algorithms import MappoConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models import MlpConfig

from mate.interop.benchmarl_tasks import MateLossCallback, MateTask, task_member_name


class TrainingLosses(Callback):
    """Keeps the mean of BenchMARL's MAPPO losses of every iteration, and counts evaluations."""

    def __init__(self) -> None:
        super().__init__()
        self.history: list[dict[str, float]] = []
        self.evaluations = 0

    def on_train_end(self, training_td: Any, group: str) -> None:  # noqa: ARG002 - BenchMARL's signature
        self.history.append({k: float(v.float().mean()) for k, v in training_td.items() if k.startswith("loss_")})

    def on_evaluation_end(self, rollouts: Any) -> None:  # noqa: ARG002
        self.evaluations += 1


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--task", default="rware-tiny-2ag")
    p.add_argument("--variant", default="cen-mate", choices=["ind-mate", "cen-mate", "mix-mate", "none"])
    p.add_argument("--iters", type=int, default=200, help="collection + training iterations")
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--frames-per-batch", type=int, default=16 * 100, help="env steps per iteration (instances x steps)")
    p.add_argument("--minibatch", type=int, default=400)
    p.add_argument("--epochs", type=int, default=4, help="MAPPO passes over each batch")
    p.add_argument("--mate-lr", type=float, default=None, help="MATE learning rate (default: MateConfig's)")
    p.add_argument("--eval-every", type=int, default=0, help="evaluate every N iterations (0: never)")
    p.add_argument(
        "--loggers", nargs="*", default=["csv"], help="BenchMARL loggers (csv, tensorboard, ...); --loggers alone: none, no files"
    )
    p.add_argument("--save-folder", default=None, help="where BenchMARL writes the experiment (default: a new temporary folder)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)

    mate_config: dict[str, Any] = {}
    if args.variant != "none":
        mate_config = {"task_embedding": args.variant, "mate": {} if args.mate_lr is None else {"lr": args.mate_lr}}
    task = getattr(MateTask, task_member_name(args.task)).get_task(config=mate_config)

    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_iters, cfg.max_n_frames = args.iters, None
    cfg.on_policy_n_envs_per_worker = args.envs
    cfg.on_policy_collected_frames_per_batch = args.frames_per_batch
    cfg.on_policy_minibatch_size = args.minibatch
    cfg.on_policy_n_minibatch_iters = args.epochs
    cfg.lr = 5e-4
    cfg.evaluation = args.eval_every > 0
    cfg.evaluation_interval = max(args.eval_every, 1) * args.frames_per_batch
    cfg.render = False
    cfg.loggers = list(args.loggers)
    cfg.create_json = bool(args.loggers)
    cfg.save_folder = args.save_folder or tempfile.mkdtemp(prefix="benchmarl-mate-")
    cfg.checkpoint_at_end = False

    algorithm = MappoConfig.get_from_yaml()
    algorithm.entropy_coef = 0.01
    mate_cb = MateLossCallback()
    rl_cb = TrainingLosses()
    callbacks: list[Callback] = [rl_cb] + ([mate_cb] if args.variant != "none" else [])
    experiment = Experiment(
        task=task,
        algorithm_config=algorithm,
        model_config=MlpConfig(num_cells=[64, 64], layer_class=torch.nn.Linear, activation_class=torch.nn.Tanh),
        seed=args.seed,
        config=cfg,
        callbacks=callbacks,
    )
    experiment.run()
    mate_losses = [h["mate/loss"] for h in mate_cb.history]
    if mate_losses:
        k = max(1, len(mate_losses) // 10)
        print(f"MATE loss: first {k} iterations {sum(mate_losses[:k]) / k:.3f}, last {k} {sum(mate_losses[-k:]) / k:.3f}")
    print(f"BenchMARL experiment folder: {experiment.folder_name}")
    return {
        "mate": mate_cb.history,
        "mappo": rl_cb.history,
        "mean_return": float(experiment.mean_return),
        "folder": str(experiment.folder_name),
    }


if __name__ == "__main__":
    main()
