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

Every module imports its client lazily (the optional dependency of the `interop` extra), so
``import mate.interop`` costs nothing.
"""
