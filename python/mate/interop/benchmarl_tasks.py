"""Our tasks as a BenchMARL environment, and MATE as a BenchMARL plug-in (MAPPO + Cen-MATE, ...).

BenchMARL 1.5.2 needs torchrl 0.11 (the main venv pins 0.14), so it lives in an overlay beside the
venv: ``pip install --no-deps --target .venv/benchmarl-overlay -r requirements/benchmarl.txt``
(``make setup`` does it), then run with ``PYTHONPATH=.venv/benchmarl-overlay``. Without it,
importing this module raises :class:`mate.errors.MissingExtraError` naming that command.

- :class:`MateTask`: a BenchMARL ``Task`` enum with one member per task of our registry at import
  (``mate.envs.list_tasks()``: the 24 built-in ones, e.g. ``MateTask.RWARE_TINY_2AG``, plus any
  task file registered before the import); ``MateTaskClass("my-task", {})`` takes any registered
  id. Each builds a :class:`mate.interop.torchrl_env.MateTorchRLEnv` of BenchMARL's
  ``num_envs`` instances (vectorised: no SerialEnv), group ``agents`` = ``agent_0..agent_{N-1}``,
  discrete actions only, ``max_steps`` the task's episode limit, no render.
- MATE: a task config ``{"task_embedding": "cen-mate"}`` (or ``ind-mate``/``mix-mate``; optional
  ``"mate_profile"`` and ``"mate"``, a dict of :class:`mate.config.train.MateConfig` fields) adds
  :class:`mate.interop.torchrl_mate.MateTransform` to the task's env transforms, so
  ``("agents", "task_embedding")`` is part of the group's observation spec and BenchMARL's models
  (MLP, ...) read ``[observation, task_embedding]`` for the policy and the critic; the embedding is
  computed without gradients (the paper's stop-gradient: no RL loss reaches the encoders).
  :class:`MateLossCallback` trains the encoder and decoder once per collected batch with
  `TaskEmbedding.update` (`mate_loss`, MATE's own Adam and gradient clip, as `mate train` does)
  on the collector's (E, T) batch (encoder BPTT; :class:`~mate.interop.torchrl_mate.MateLoss`
  turns it into our rollout). It logs ``mate/loss``, ``mate/obs_loss``, ``mate/rew_loss`` and
  ``mate/kl_loss`` to BenchMARL's loggers, keeps them in ``history``, and saves MATE's weights
  and optimiser in the experiment's checkpoints.

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models import MlpConfig
    from mate.interop.benchmarl_tasks import MateLossCallback, MateTask

    task = MateTask.RWARE_TINY_2AG.get_task(config={"task_embedding": "cen-mate"})
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
               seed=0, config=ExperimentConfig.get_from_yaml(), callbacks=[MateLossCallback()]).run()
"""

from __future__ import annotations

import copy
import importlib.util
from typing import Any

from mate.errors import ConfigError, MissingExtraError

OVERLAY_COMMAND = "pip install --no-deps --target .venv/benchmarl-overlay -r requirements/benchmarl.txt"


def _missing(module: str, why: str) -> MissingExtraError:
    return MissingExtraError(
        f"mate.interop.benchmarl_tasks needs BenchMARL 1.5.2 with torchrl 0.11 ({why}); its overlay: "
        f"{OVERLAY_COMMAND}, then run with PYTHONPATH=.venv/benchmarl-overlay (README, 'BenchMARL')",
        extra="benchmarl",
        module=module,
    )


if importlib.util.find_spec("benchmarl") is None:
    raise _missing("benchmarl", "benchmarl is not installed")
try:
    from benchmarl.environments import Task, TaskClass
    from benchmarl.experiment import Callback
except ImportError as err:  # e.g. benchmarl beside torchrl 0.14 (no SyncDataCollector)
    raise _missing(str(err.name or "benchmarl"), f"importing it failed: {err}") from err

import torch  # noqa: E402 - after the check above
from torchrl.data import Composite  # noqa: E402
from torchrl.envs import EnvBase, Transform  # noqa: E402

from mate import envs  # noqa: E402
from mate.algo.mate import TaskEmbedding, mate_valid  # noqa: E402
from mate.interop.torchrl_env import MateTorchRLEnv  # noqa: E402
from mate.interop.torchrl_mate import EMBEDDING_KEY, MateLoss, MateTransform, make_task_embedding  # noqa: E402

__all__ = ["MateLossCallback", "MateTask", "MateTaskClass", "task_member_name"]

GROUP = "agents"
VARIANTS = ("ind-mate", "cen-mate", "mix-mate")
CONFIG_KEYS = ("task_embedding", "mate_profile", "mate")


def task_member_name(task_id: str) -> str:
    """The `MateTask` member of a task id: ``rware-tiny-2ag`` → ``RWARE_TINY_2AG``."""
    return task_id.upper().replace("-", "_").replace(".", "_")


class MateTaskClass(TaskClass):
    """One of our tasks for BenchMARL: `name` is a registry id or a `MateTask` member name;
    `config` the MATE keys of the module doc (empty: no task embedding)."""

    def __init__(self, name: str, config: dict[str, Any] | None):
        super().__init__(name, config)
        unknown = sorted(set(self.config) - set(CONFIG_KEYS))
        if unknown:
            raise ConfigError(f"unknown MateTask config keys {unknown}; known: {list(CONFIG_KEYS)}")
        variant = self.config.get("task_embedding")
        if variant is not None and variant not in VARIANTS:
            raise ConfigError(f"task_embedding must be one of {list(VARIANTS)} or None, got {variant!r}")
        self.task_id = _task_id(name)
        self.task_embedding: TaskEmbedding | None = None  # built with the experiment's envs

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None, device: Any) -> Any:
        if continuous_actions:
            raise ConfigError(f"{self.task_id} has discrete actions only")
        task_id = self.task_id
        return lambda: MateTorchRLEnv(task_id, num_envs, seed=seed, device=device)

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def max_steps(self, env: EnvBase) -> int:  # noqa: ARG002 - BenchMARL's signature
        return int(envs.task_info(self.task_id).episode_limit)

    def has_render(self, env: EnvBase) -> bool:  # noqa: ARG002
        return False

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:  # noqa: ARG002
        n = envs.task_info(self.task_id).n_agents
        return {GROUP: [f"agent_{i}" for i in range(n)]}

    def observation_spec(self, env: EnvBase) -> Composite:
        """The group's model inputs: ``observation`` (and ``task_embedding`` with MATE); the
        ``variant`` index and MATE's root keys stay in the data but are no model input."""
        spec = env.full_observation_spec_unbatched.clone()
        group = spec[GROUP]
        keep = [k for k in ("observation", EMBEDDING_KEY[1]) if k in group]
        return Composite({GROUP: Composite({k: group[k] for k in keep}, shape=group.shape)})

    def info_spec(self, env: EnvBase) -> Composite | None:  # noqa: ARG002
        return None

    def state_spec(self, env: EnvBase) -> Composite | None:  # noqa: ARG002
        return None

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:  # noqa: ARG002
        return None

    @staticmethod
    def env_name() -> str:
        return "mate"

    def get_env_transforms(self, env: EnvBase) -> list[Transform]:
        """With a task embedding: a fresh `TaskEmbedding` sized for `env` (BenchMARL seeded
        torch before) in a `MateTransform`; BenchMARL clones transforms shallowly, so its
        training and evaluation envs share these modules with `task_embedding`."""
        variant = self.config.get("task_embedding")
        if variant is None:
            self.task_embedding = None
            return []
        settings = dict(self.config.get("mate") or {})
        self.task_embedding = make_task_embedding(variant, env, self.config.get("mate_profile") or "paper", **settings)
        return [MateTransform(self.task_embedding)]

    def __getstate__(self) -> dict[str, Any]:  # BenchMARL pickles the task (config.pkl)
        state = dict(self.__dict__)
        state["task_embedding"] = None
        return state


def _task_id(name: str) -> str:
    known = {t.id: t.id for t in envs.list_tasks()}
    known.update({task_member_name(t): t for t in list(known)})
    if name in known:
        return known[name]
    if name.upper() in known:  # BenchMARL lower-cases names in places
        return known[name.upper()]
    raise ConfigError(f"unknown task {name!r} for BenchMARL; registered: {sorted(t for t in known if t == t.lower())}")


class MateTask(Task):
    """Every task of our registry at import, as BenchMARL task enum members (the module doc)."""

    _ignore_ = ["_namespace", "_info"]
    _namespace = vars()
    for _info in envs.list_tasks():
        _namespace[task_member_name(_info.id)] = None

    @staticmethod
    def associated_class() -> type[MateTaskClass]:
        return MateTaskClass

    @property
    def task_id(self) -> str:
        return _task_id(self.name)

    def get_from_yaml(self, path: str | None = None) -> MateTaskClass:
        """BenchMARL's default config comes from its own yaml folder; ours is empty (no embedding),
        or read from `path`."""
        if path is None:
            return self.get_task(config={})
        from benchmarl.utils import _read_yaml_config

        return self.get_task(config=_read_yaml_config(path))


class MateLossCallback(Callback):
    """Trains the task embedding of a `MateTaskClass` with a ``task_embedding`` config (see the
    module doc): `updates_per_batch` MATE steps on every collected batch."""

    def __init__(self, updates_per_batch: int = 1):
        super().__init__()
        if updates_per_batch < 1:
            raise ConfigError(f"updates_per_batch must be >= 1, got {updates_per_batch}")
        self.updates_per_batch = updates_per_batch
        self.history: list[dict[str, float]] = []
        self._loss: MateLoss | None = None

    @property
    def task_embedding(self) -> TaskEmbedding:
        assert self._loss is not None, "the callback's experiment is not set up"
        return self._loss.mate

    def on_setup(self) -> None:
        task = self.experiment.task
        mate = getattr(task, "task_embedding", None)
        if not isinstance(task, MateTaskClass) or mate is None:
            raise ConfigError('MateLossCallback needs a MateTask with a task embedding: get_task(config={"task_embedding": "cen-mate"})')
        self._loss = MateLoss(mate)

    def on_batch_collected(self, batch: Any) -> None:
        loss = self._loss
        assert loss is not None
        rollout = loss.rollout(batch.detach())
        valid = mate_valid(rollout, loss.mate.profile)
        metrics: dict[str, torch.Tensor] = {}
        for _ in range(self.updates_per_batch):
            metrics = loss.mate.update(rollout, valid) or metrics
        logged = {k: float(v) for k, v in metrics.items() if v.dim() == 0}
        if logged:
            self.history.append(logged)
            self.experiment.logger.log({f"train/{k}": v for k, v in logged.items()}, step=self.experiment.n_iters_performed)

    def on_state_dict(self, state_dict: dict[str, Any]) -> None:
        mate = self.task_embedding
        state_dict["mate_task_embedding"] = copy.deepcopy(mate.state_dict())
        if mate.optimiser is not None:
            state_dict["mate_optimiser"] = copy.deepcopy(mate.optimiser.state_dict())

    def on_load_state_dict(self, state_dict: dict[str, Any]) -> None:
        mate = self.task_embedding
        mate.load_state_dict(state_dict["mate_task_embedding"])
        if mate.optimiser is not None and "mate_optimiser" in state_dict:
            mate.optimiser.load_state_dict(state_dict["mate_optimiser"])
