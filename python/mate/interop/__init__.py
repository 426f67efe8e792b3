"""The batched env (:class:`mate.envs.VecEnv`) inside the tools MARL users already run, and
MATE as a module they can plug into their own trainer.

Each adapter wraps one `VecEnv` (E instances stepped in one native call, buffers written in
place) in a client's own vector API, so a client steps E·N agent-steps per call instead of going
through the per-agent dicts of the PettingZoo adapter:

- :mod:`mate.interop.gym_vector`: a Gymnasium ``VectorEnv`` (observations (E, N, D), actions
  (E, N), the team reward (E,); same-step autoreset with ``final_obs`` in the infos);
- :mod:`mate.interop.sb3_vec`: a Stable-Baselines3 ``VecEnv`` of parameter-shared agents (every
  agent of every instance is one SB3 env: E·N rows of (D,));
- :mod:`mate.interop.torchrl_env`: a TorchRL ``EnvBase`` with batch size (E,) and a multi-agent
  group ``agents`` (the layout of TorchRL's MAPPO/IPPO tutorials and BenchMARL).
- :mod:`mate.interop.rllib_env`: RLlib (new API stack): ``MateMultiAgentEnvRunner`` steps one
  ``VecEnv`` as RLlib's multi-agent vector env, ``MateTeamVectorEnv`` is the team as one agent
  for RLlib's batched single-agent runner (``multi_agent_config`` / ``team_config`` set them up).

- :mod:`mate.interop.torchrl_mate`: MATE for any TorchRL trainer (MAPPO, IPPO, ...): the task
  encoder as an env transform that adds the embedding to the policy's input without gradients,
  and `MateLoss`, our `TaskEmbedding.loss` on a collector's batch (docs/examples/ has MAPPO +
  Cen-MATE on rware-tiny-2ag).
- :mod:`mate.interop.benchmarl_tasks`: our registry's tasks as a BenchMARL environment
  (`MateTask.RWARE_TINY_2AG`, ...) and MATE inside a BenchMARL experiment (a task config adds the
  embedding to the models' input, `MateLossCallback` trains it; docs/examples/ has MAPPO +
  Cen-MATE). BenchMARL 1.5.2 needs torchrl 0.11, so it runs from an overlay beside the venv
  (requirements/benchmarl.txt, ``PYTHONPATH=.venv/benchmarl-overlay``).

Every module imports its client lazily (the optional dependency of the `interop` extra), so
``import mate.interop`` costs nothing.
"""
