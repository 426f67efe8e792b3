"""PettingZoo's render conformance test: every render mode PettingZoo knows, `human` included.

`render_mode="human"` prints the text picture (the `ansi` render) to stdout on every `render()`
and returns None, as many PettingZoo envs' text `human` modes do: no window library is a
dependency of the base install, and stdout works on a headless machine too. PettingZoo's
`render_test` drives the env through the AEC API, so the parallel env goes through PettingZoo's
own `parallel_to_aec` on the way."""

from __future__ import annotations

import pytest
from pettingzoo.test import parallel_api_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

from mate import envs
from mate.errors import ConfigError

ONE_PER_FAMILY = ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"]


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_pettingzoo_render_test_passes(task, capsys):
    render_test(lambda render_mode: parallel_to_aec(envs.make(task, seed=0, render_mode=render_mode)))
    assert envs.make(task, seed=0).metadata["render_modes"] == ["rgb_array", "ansi", "human"]
    assert capsys.readouterr().out.strip()  # human printed its pictures


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_human_render_prints_the_text_picture(task, capsys):
    human = envs.make(task, seed=3, render_mode="human")
    ansi = envs.make(task, seed=3, render_mode="ansi")
    human.reset()
    ansi.reset()
    capsys.readouterr()
    assert human.render() is None
    text = ansi.render()
    assert capsys.readouterr().out == (text if text.endswith("\n") else text + "\n")


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_parallel_api_with_human_render(task, capsys):
    env = envs.make(task, seed=0, render_mode="human")
    parallel_api_test(env, num_cycles=envs.task_info(task).episode_limit + 5)


def test_unknown_render_mode_is_a_config_error():
    with pytest.raises(ConfigError, match="'human'"):
        envs.make("rware-tiny-2ag", render_mode="window")
