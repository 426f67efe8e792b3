"""PettingZoo's render conformance test: every render mode PettingZoo knows, `human` included.

`render_mode="human"` shows the `rgb_array` frame in a pygame window (the `render` extra). The
tests draw into pygame's off-screen window (`SDL_VIDEODRIVER=dummy`) and read the pixels back;
without a display and without that setting, `make` refuses `human` with a ConfigError.
PettingZoo's `render_test` drives the env through the AEC API, so the parallel env goes through
PettingZoo's own `parallel_to_aec` on the way."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

from mate import envs
from mate.errors import ConfigError, MissingExtraError

pygame = pytest.importorskip("pygame", reason="the render extra (requirements/render.txt)")

ONE_PER_FAMILY = ["rware-tiny-2ag", "lbf-8x8-2p-2f", "bpush-small-2ag", "mpe-navigation-pen1"]


@pytest.fixture
def offscreen(monkeypatch):
    """pygame's off-screen video driver: a window without a display."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    yield
    pygame.display.quit()


def _shown() -> np.ndarray:
    """The pixels of the open window, as an (H, W, 3) frame."""
    return pygame.surfarray.array3d(pygame.display.get_surface()).transpose(1, 0, 2)


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_pettingzoo_render_test_passes(task, offscreen):
    render_test(lambda render_mode: parallel_to_aec(envs.make(task, seed=0, render_mode=render_mode)))
    assert envs.make(task, seed=0).metadata["render_modes"] == ["rgb_array", "ansi", "human"]


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_human_render_shows_the_rgb_frame_in_a_window(task, offscreen):
    human = envs.make(task, seed=3, render_mode="human")
    frames = envs.make(task, seed=3, render_mode="rgb_array")
    human.reset()
    frames.reset()
    for step in range(3):
        assert human.render() is None
        frame = frames.render()
        assert pygame.display.get_caption()[0] == f"mate: {task}"
        assert np.array_equal(_shown(), frame), f"step {step}: the window does not show the frame"
        actions = dict.fromkeys(human.agents, 1)
        human.step(actions)
        frames.step(actions)
    human.close()
    assert not pygame.display.get_init()  # close() closes the window


def test_a_copy_of_a_human_env_renders_into_its_own_window(offscreen):
    env = envs.make("lbf-8x8-2p-2f", seed=1, render_mode="human")
    env.reset()
    env.render()
    for clone in (copy.deepcopy(env), pickle.loads(pickle.dumps(env)), copy.copy(env)):
        assert clone._window is not env._window
        assert clone.render() is None
        assert np.array_equal(_shown(), clone._env.render_rgb())


def test_human_render_without_a_display_is_a_clear_error(monkeypatch):
    for name in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(envs.sys, "platform", "linux")
    with pytest.raises(ConfigError, match="no display .*DISPLAY.*'rgb_array'.*SDL_VIDEODRIVER=dummy"):
        envs.make("rware-tiny-2ag", render_mode="human")
    envs.make("rware-tiny-2ag", render_mode="rgb_array")  # the other modes need no display


def test_human_render_without_pygame_names_the_extra(monkeypatch, offscreen):
    real = envs.importlib.util.find_spec
    monkeypatch.setattr(envs.importlib.util, "find_spec", lambda name, *a: None if name == "pygame" else real(name, *a))
    with pytest.raises(MissingExtraError, match=r"mate-rl\[render\]"):
        envs.make("rware-tiny-2ag", render_mode="human")


@pytest.mark.parametrize("task", ONE_PER_FAMILY)
def test_parallel_api_with_human_render(task, offscreen):
    env = envs.make(task, seed=0, render_mode="human")
    parallel_api_test(env, num_cycles=envs.task_info(task).episode_limit + 5)


def test_unknown_render_mode_is_a_config_error():
    with pytest.raises(ConfigError, match="'human'"):
        envs.make("rware-tiny-2ag", render_mode="window")
