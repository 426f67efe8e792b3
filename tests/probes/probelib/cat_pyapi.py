"""`python-api`: mate.envs / mate._core called with bad arguments, from one child interpreter
(restarted after a snippet that kills or hangs it; see pyapi_child.py).

Rule: a refusal is clean when it is a `MateError` subclass (python/mate/errors.py; they also
subclass the fitting builtin), or the `TypeError` Python itself raises for a call of the wrong
arity or keyword. A bare TypeError / OverflowError / ValueError / RuntimeError / IndexError /
KeyError ... from PyO3, numpy or the wrappers counts as a traceback (column 3), and so does a
dead child (segfault, abort) or a snippet that does not return within its timeout. A call that
returns where the input was invalid, or a failed call that changed the env's state, is 'wrong'.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import random
import subprocess
import threading
import time
from pathlib import Path

from probelib import core
from probelib.core import PY, Case, Result, Work

T = "'lbf-8x8-2p-2f'"
SEEDS = [
    ("-1", "error"),
    ("1.5", "error"),
    ("True", "error"),
    ("False", "error"),
    ("2**64", "error"),
    ("2**64 - 1", "ok"),
    ("2**63", "ok"),
    ("'0'", "error"),
    ("np.int64(-1)", "error"),
    ("np.uint64(2**64 - 1)", "ok"),
    ("float('nan')", "error"),
    ("None", "ok"),
    ("np.float64(1.0)", "error"),
    ("10**100", "error"),
]
NUM_ENVS = [
    ("True", "error"),
    ("0", "error"),
    ("-1", "error"),
    ("2**40", "error"),
    ("65537", "error"),
    ("1.5", "error"),
    ("'4'", "error"),
    ("None", "error"),
    ("np.int64(2)", "ok"),
    ("2**64", "error"),
]
INDEX = [
    ("-1", "error"),
    ("True", "error"),
    ("1.5", "error"),
    ("2**64", "error"),
    ("99", "error"),
    ("None", "any"),
    ("'0'", "error"),
    ("np.int32(0)", "ok"),
]
TASKS = [
    ("None", "error"),
    ("123", "error"),
    ("''", "error"),
    ("'nope'", "error"),
    ("b'lbf-8x8-2p-2f'", "error"),
    ("'lbf-8x8-2p-2f\\x00'", "error"),
    ("1.5", "error"),
    ("['lbf-8x8-2p-2f']", "error"),
    ("'x' * 10**6", "error"),
    (T, "ok"),
]

_specs: list[tuple[str, str, str, float]] = []


def spec(cid: str, code: str, expected: str, timeout: float = 20.0) -> None:
    _specs.append((cid, code, expected, timeout))


def _build() -> None:
    _specs.clear()
    # constructors
    for i, (t, exp) in enumerate(TASKS):
        spec(f"make-task[{i}]={t[:30]}", f"envs.make({t})", exp)
        spec(f"core.Env-task[{i}]={t[:30]}", f"core.Env({t})", exp)
        spec(f"VecEnv-task[{i}]={t[:30]}", f"envs.VecEnv({t}, 2)", exp)
        spec(f"task_info[{i}]={t[:30]}", f"envs.task_info({t})", exp)
    for i, (s, exp) in enumerate(SEEDS):
        spec(f"make-seed[{i}]={s}", f"envs.make({T}, seed={s}).reset()", exp)
        spec(f"core.Env-seed[{i}]={s}", f"core.Env({T}, {s}).reset()", exp)
        spec(f"VecEnv-seed[{i}]={s}", f"envs.VecEnv({T}, 2, seed={s}).reset()", exp)
        spec(f"core.VecEnv-seed[{i}]={s}", f"core.VecEnv({T}, 2, {s})", exp)
        spec(f"env.reset-seed[{i}]={s}", f"e = fresh(); keeps_state(e, lambda: e.reset(seed={s}))", exp)
        spec(f"vec.reset-seed[{i}]={s}", f"v = vfresh(); v.reset(seed={s})", exp)
        spec(f"core.Env.reset-seed[{i}]={s}", f"e = core.Env({T}, 0); e.reset({s})", exp)
    for i, (n, exp) in enumerate(NUM_ENVS):
        spec(f"VecEnv-num_envs[{i}]={n}", f"envs.VecEnv({T}, {n})", exp)
        spec(f"core.VecEnv-num_envs[{i}]={n}", f"core.VecEnv({T}, {n})", exp)
    for i, (v, exp) in enumerate(INDEX):
        vexp = "ok" if v == "None" else ("ok" if v == "np.int32(0)" else exp)
        spec(f"make-variant[{i}]={v}", f"envs.make({T}, variant={v}).reset()", vexp)
        spec(f"core.Env-variant[{i}]={v}", f"core.Env({T}, 0, {v}).reset()", vexp)
        spec(f"vec.set_fixed_variant[{i}]={v}", f"vfresh().set_fixed_variant({v})", vexp)
        spec(f"vec.reset_env[{i}]={v}", f"vfresh().reset_env({v})", exp if v != "None" else "error")
        spec(f"vec.render[{i}]={v}", f"vfresh().render({v})", exp)
        spec(
            f"core.vec.render_rgb[{i}]={v}",
            f"v = core.VecEnv({T}, 2, 0); o = np.zeros((2, 2, 75), np.float32); v.reset(o); v.render_rgb({v})",
            vexp,
        )
    # 'human' is a supported mode (it prints the text picture: PettingZoo's render_test); 'window' is not
    for i, r in enumerate(["'window'", "''", "1", "'ANSI'"]):
        spec(f"make-render_mode[{i}]={r}", f"envs.make({T}, render_mode={r})", "error")
    spec("make-render_mode-human-is-supported", f"e = envs.make({T}, render_mode='human'); e.reset(); e.render()", "ok")
    for i, a in enumerate(["'yes'", "2", "None"]):
        spec(f"VecEnv-autoreset[{i}]={a}", f"envs.VecEnv({T}, 2, autoreset={a})", "any")

    # actions of the PettingZoo env
    acts = [
        ("{}", "error"),
        ("{'agent_0': 0}", "error"),
        ("{'agent_0': 0, 'agent_1': 0, 'agent_9': 0}", "error"),
        ("{'agent_0': -1, 'agent_1': 0}", "error"),
        ("{'agent_0': 6, 'agent_1': 0}", "error"),
        ("{'agent_0': 2**64, 'agent_1': 0}", "error"),
        ("{'agent_0': 1.5, 'agent_1': 0}", "error"),
        ("{'agent_0': True, 'agent_1': 0}", "error"),
        ("{'agent_0': '1', 'agent_1': 0}", "error"),
        ("{'agent_0': None, 'agent_1': 0}", "error"),
        ("{'agent_0': np.array([1]), 'agent_1': 0}", "error"),
        ("{'agent_0': np.uint64(2**64 - 1), 'agent_1': 0}", "error"),
        ("{'agent_0': np.int64(1), 'agent_1': np.int8(2)}", "ok"),
        ("None", "error"),
        ("[0, 0]", "error"),
    ]
    for i, (a, exp) in enumerate(acts):
        spec(f"env.step-actions[{i}]={a[:40]}", f"e = fresh(); keeps_state(e, lambda: e.step({a}))", exp)
    core_acts = [
        ("np.array([0, 0], np.float64)", "error"),
        ("np.array([0, 0, 0])", "error"),
        ("np.array([[0, 0]])", "error"),
        ("np.array([-1, 0])", "error"),
        ("np.array([6, 0])", "error"),
        ("np.array([2**63 - 1, 0])", "error"),
        ("np.array([0, 0], np.uint64)", "any"),
        ("np.array([True, False])", "error"),
        ("None", "error"),
        ("'ab'", "error"),
        ("[0, 0]", "any"),
        ("np.array([0, 0], np.int8)", "any"),
    ]
    for i, (a, exp) in enumerate(core_acts):
        spec(f"core.Env.step[{i}]={a[:40]}", f"e = core.Env({T}, 0); e.reset(); keeps_state(e, lambda: e.step({a}))", exp)
    vec_acts = [
        ("np.zeros((4, 2), np.float64)", "error"),
        ("np.zeros((4, 2), np.float32)", "error"),
        ("np.zeros((4, 2), bool)", "error"),
        ("np.zeros((4,), np.int64)", "error"),
        ("np.zeros((4, 2, 1), np.int64)", "error"),
        ("np.zeros((5, 2), np.int64)", "error"),
        ("np.zeros((), np.int64)", "error"),
        ("np.full((4, 2), -1, np.int64)", "error"),
        ("np.full((4, 2), 6, np.int64)", "error"),
        ("np.full((4, 2), 2**63 - 1, np.int64)", "error"),
        ("np.full((4, 2), 2**64 - 1, np.uint64)", "error"),
        ("np.zeros((4, 2), object)", "error"),
        ("[[0, 0]] * 4", "any"),
        ("np.zeros((4, 4), np.int64)[:, ::2]", "ok"),
        ("None", "error"),
        ("'abc'", "error"),
        ("np.zeros((4, 2), np.int8)", "any"),
        ("np.zeros((0, 2), np.int64)", "error"),
    ]
    for i, (a, exp) in enumerate(vec_acts):
        spec(
            f"vec.step[{i}]={a[:40]}",
            f"v = vfresh(); before = v.get_state()\ntry:\n    v.step({a})\nexcept BaseException:\n    assert v.get_state() == before, 'state changed'\n    raise",
            exp,
        )
    bufs = {
        "obs float64": "obs = np.zeros((4, 2, 75), np.float64)",
        "obs wrong shape": "obs = np.zeros((4, 2, 74), np.float32)",
        "obs read-only": "obs = np.zeros((4, 2, 75), np.float32); obs.flags.writeable = False",
        "obs non-contiguous": "obs = np.zeros((4, 2, 150), np.float32)[:, :, ::2]",
        "rewards float64": "rew = np.zeros((4, 2), np.float64)",
        "terminated int": "term = np.zeros(4, np.int64)",
        "final_obs aliases obs": "fin = obs",
        "rewards aliases terminated": "buf = np.zeros(32, np.uint8); rew = buf.view(np.float32).reshape(4, 2); term = buf[:4].view(bool)",
        "obs None": "obs = None",
        "obs list": "obs = [[0.0] * 75] * 8",
    }
    for name, setup in bufs.items():
        code = (
            f"v = core.VecEnv({T}, 4, 0)\nobs = np.zeros((4, 2, 75), np.float32); v.reset(obs)\n"
            "rew = np.zeros((4, 2), np.float32); term = np.zeros(4, bool); trunc = np.zeros(4, bool); fin = np.zeros((4, 2, 75), np.float32)\n"
            f"{setup}\nv.step(np.zeros((4, 2), np.int64), obs, rew, term, trunc, fin)"
        )
        spec(f"core.VecEnv.step-buffers={name}", code, "error")
        spec(
            f"core.VecEnv.reset-buffers={name}",
            f"v = core.VecEnv({T}, 4, 0)\nobs = np.zeros((4, 2, 75), np.float32)\nrew=term=trunc=fin=None\n{setup}\nv.reset(obs)",
            "error" if name.startswith("obs") else "any",
        )

    # set_state with bad states
    mutations = [
        ("episode_length", "10**6"),
        ("episode_length", "2**32 - 1"),
        ("episode_length", "2**64"),
        ("episode_length", "-1"),
        ("episode_length", "'x'"),
        ("episode_length", "None"),
        ("episode_length", "1.5"),
        ("episode_length", "True"),
        ("episode_length", "50"),
        ("phase", "'bogus'"),
        ("phase", "None"),
        ("phase", "5"),
        ("variant", "-1"),
        ("variant", "99"),
        ("variant", "'x'"),
        ("task", "'mpe-navigation-pen1'"),
        ("task", "'nope'"),
        ("task", "None"),
        ("rng", "[]"),
        ("rng", "['zz'] * 4"),
        ("rng", "None"),
        ("rng", "['0' * 16] * 4"),
        ("episode_returns", "[]"),
        ("episode_returns", "[1.0]"),
        ("episode_returns", "['x', 'y']"),
        ("episode_returns", "[float('nan'), float('inf')]"),
        ("env", "{}"),
        ("env", "None"),
        ("env", "'x'"),
        ("fixed_variant", "99"),
        ("fixed_variant", "-1"),
        ("fixed_variant", "'x'"),
    ]
    for i, (key, val) in enumerate(mutations):
        code = f"e = fresh(); s = e.get_state(); s[{key!r}] = {val}\nkeeps_state(e, lambda: e.set_state(s))"
        exp = "any" if (key == "rng" and val.startswith("['0'")) or (key == "episode_length" and val == "50") else "error"
        spec(f"env.set_state[{i}]-{key}={val[:20]}", code, exp)
        vcode = f"v = vfresh(n=2); s = v.get_state(); s[1][{key!r}] = {val}\nbefore = v.get_state()\ntry:\n    v.set_state(s)\nexcept BaseException:\n    assert v.get_state() == before, 'state changed'\n    raise"
        spec(f"vec.set_state[{i}]-{key}={val[:20]}", vcode, exp)
    for key in ("env", "episode_length", "phase", "rng", "task", "variant", "episode_returns"):
        spec(
            f"env.set_state-drop-{key}", f"e = fresh(); s = e.get_state(); del s[{key!r}]\nkeeps_state(e, lambda: e.set_state(s))", "error"
        )
    spec("env.set_state-extra-key", "e = fresh(); s = e.get_state(); s['surprise'] = 1\nkeeps_state(e, lambda: e.set_state(s))", "any")
    for i, whole in enumerate(["None", "5", "[]", "'x'", "{}", "b'x'"]):
        spec(f"env.set_state-whole[{i}]={whole}", f"e = fresh(); keeps_state(e, lambda: e.set_state({whole}))", "error")
        spec(f"vec.set_state-whole[{i}]={whole}", f"v = vfresh(n=2); v.set_state({whole})", "error")
    lbf = [
        ("players[0].pos", "s['env']['players'][0]['pos'] = [100, 100]"),
        ("players[0].pos neg", "s['env']['players'][0]['pos'] = [-1, 0]"),
        ("players[0].level", "s['env']['players'][0]['level'] = 2**40"),
        ("foods[0].level", "s['env']['foods'][0]['level'] = -1"),
        ("foods[0].pos", "s['env']['foods'][0]['pos'] = [2**32, 0]"),
        ("foods many", "s['env']['foods'] = s['env']['foods'] * 1000"),
        ("players none", "s['env']['players'] = []"),
    ]
    for name, mut in lbf:
        spec(
            f"env.set_state-lbf-{name}",
            f"e = fresh(); s = copy.deepcopy(e.get_state())\n{mut}\nkeeps_state(e, lambda: e.set_state(s))",
            "error",
        )
    # a reachable state: LBF players that swap pass through each other and may share a cell
    # (rust/mate-envs/src/lbf.rs, "LBF quirks"), so set_state must take it
    spec(
        "env.set_state-lbf-players overlap",
        "e = fresh(); s = copy.deepcopy(e.get_state())\ns['env']['players'][1]['pos'] = list(s['env']['players'][0]['pos'])\n"
        "e.set_state(s); assert e.get_state()['env']['players'][1]['pos'] == s['env']['players'][0]['pos']",
        "ok",
    )
    spec("vec.set_state-wrong-length", "v = vfresh(n=2); s = v.get_state(); v.set_state(s + s)", "error")
    spec(
        "vec.set_state-other-task",
        "v = vfresh(n=2); w = envs.VecEnv('mpe-navigation-pen1', 2, seed=0); w.reset(); v.set_state(w.get_state())",
        "error",
    )
    for i, blob in enumerate(["b''", "b'garbage'", "'str'", "b'[1, 2]'", "b'[[], []]'", "b'[' * 100000", "None", 'b\'["x", "y"]\'']):
        spec(
            f"vec.set_rng_state[{i}]={blob[:20]}",
            f"v = vfresh(n=2); before = v.get_state()\ntry:\n    v.set_rng_state({blob})\nexcept BaseException:\n    assert v.get_state() == before, 'state changed'\n    raise",
            "error",
        )

    # task registration
    reg = [
        ("''", "error"),
        ("'x'", "error"),
        ("'[[task]]'", "error"),
        ("'[[task]]\\nid=\"pa\"'", "error"),
        ('\'[[task]]\\nid="pb"\\nenv="lbf"\\nsize=0\\nplayers=2\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="pc"\\nenv="lbf"\\nsize=18446744073709551616\\nplayers=2\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="pd"\\nenv="lbf"\\nsize=-1\\nplayers=2\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="pe"\\nenv="lbf"\\nsize=8\\nplayers=0\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="pf"\\nenv="lbf"\\nsize=8\\nplayers=1000000\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="pg"\\nenv="lbf"\\nsize=1e400\\nplayers=2\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="lbf-8x8-2p-2f"\\nenv="lbf"\\nsize=8\\nplayers=2\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="ph"\\nenv="bpush"\\nsize=100000\'', "error"),
        ('\'[[task]]\\nid="pi"\\nenv="mpe"\\nn_agents=1000000\'', "error"),
        ('\'[[task]]\\nid="pj"\\nenv="rware"\\nn_agents=2\\nlayouts=["..\\\\n.x\\\\n"]\'', "error"),
        ("'[[task]]\\nid=\"pk\"\\nenv=\"rware\"\\nn_agents=2\\nlayouts=[\"' + ('.' * 100000 + '\\\\n') * 3 + '\"]'", "error"),
        ('\'[[task]]\\nid="pl"\\nenv="nope"\'', "error"),
        ('\'[[task]]\\nid=""\\nenv="lbf"\\nsize=8\\nplayers=2\\nfoods=1\'', "error"),
        ('\'[[task]]\\nid="pm"\\nenv="lbf"\\nsize=8\\nplayers=2\\nfoods=1\\ntypo=1\'', "error"),
        ('\'[[task]]\\nid="pn"\\nenv="lbf"\\nsize=8\\nplayers=2\\nfoods=1\\npenalty=nan\'', "error"),
        ("'x' * (8 << 20)", "error"),
        ('\'[[task]]\\nid="po"\\nenv="lbf"\\nsize=8\\nplayers=2\\nfoods=1\'', "ok"),
    ]
    for i, (text, exp) in enumerate(reg):
        spec(f"register_tasks-toml[{i}]", f"envs.register_tasks({text})", exp)
    for i, (text, fmt, exp) in enumerate(
        [
            ("'{'", "'json'", "error"),
            ("'[' * 100000 + ']' * 100000", "'json'", "error"),
            ("'{\"task\": 5}'", "'json'", "error"),
            ('\'{"task": [{"id": "pq", "env": "lbf", "size": 8, "players": 2, "foods": 1}]}\'', "'json'", "ok"),
            ("'[[task]]'", "'yaml'", "error"),
            ("'[[task]]'", "None", "error"),
            ("None", "'toml'", "error"),
            ("b'[[task]]'", "'toml'", "error"),
            ('\'{"task": [{"id": "pr", "env": "lbf", "size": 1e308, "players": 2, "foods": 1}]}\'', "'json'", "error"),
        ]
    ):
        spec(f"register_tasks-fmt[{i}]", f"envs.register_tasks({text}, {fmt})", exp)
    files = [
        ("nonexistent", "TMP + '/nope.toml'", "error"),
        ("folder", "TMP", "error"),
        ("/dev/zero", "'/dev/zero'", "error"),
        ("fifo", "(os.mkfifo(TMP + '/f.toml'), TMP + '/f.toml')[1]", "error"),
        ("sparse-2G", "(open(TMP + '/s.toml', 'wb').truncate(2 << 30), TMP + '/s.toml')[1]", "error"),
        ("txt-ext", "(open(TMP + '/t.txt', 'w').write('[[task]]'), TMP + '/t.txt')[1]", "error"),
        ("None", "None", "error"),
        ("int", "3", "error"),
        ("non-utf8-name", "os.fsdecode(os.fsencode(TMP) + b'/\\xff.toml')", "error"),
        ("link-to-dev-zero", "(os.symlink('/dev/zero', TMP + '/z.toml'), TMP + '/z.toml')[1]", "error"),
        (
            "valid",
            "(open(TMP + '/ok.toml', 'w').write('[[task]]\\nid=\"ps\"\\nenv=\"lbf\"\\nsize=8\\nplayers=2\\nfoods=1\\n'), TMP + '/ok.toml')[1]",
            "ok",
        ),
    ]
    for name, path, exp in files:
        spec(f"register_task_file-{name}", f"envs.register_task_file({path})", exp, 20)

    # save_gif
    frame = "np.zeros((8, 8, 3), np.uint8)"
    gifs = [
        ("dir missing", f"envs.save_gif(TMP + '/no/such/x.gif', [{frame}])", "error"),
        ("path is dir", f"envs.save_gif(TMP, [{frame}])", "error"),
        ("no frames", "envs.save_gif(TMP + '/a.gif', [])", "error"),
        ("float frames", "envs.save_gif(TMP + '/b.gif', [np.zeros((8, 8, 3), np.float64) + 0.5])", "any"),
        ("2-D frame", "envs.save_gif(TMP + '/c.gif', [np.zeros((8, 8), np.uint8)])", "error"),
        ("4 channels", "envs.save_gif(TMP + '/d.gif', [np.zeros((8, 8, 4), np.uint8)])", "error"),
        ("empty frame", "envs.save_gif(TMP + '/e.gif', [np.zeros((0, 0, 3), np.uint8)])", "any"),
        ("mixed sizes", f"envs.save_gif(TMP + '/f.gif', [{frame}, np.zeros((9, 9, 3), np.uint8)])", "error"),
        ("delay -1", f"envs.save_gif(TMP + '/g.gif', [{frame}], -1)", "error"),
        ("delay 2**16", f"envs.save_gif(TMP + '/h.gif', [{frame}], 2**16)", "error"),
        ("delay 2**64", f"envs.save_gif(TMP + '/i.gif', [{frame}], 2**64)", "error"),
        ("path None", f"envs.save_gif(None, [{frame}])", "error"),
        ("/dev/full", f"envs.save_gif('/dev/full', [{frame}])", "error"),
        ("huge side", "envs.save_gif(TMP + '/j.gif', [np.zeros((70000, 1, 3), np.uint8)])", "error"),
        ("frames not list", f"envs.save_gif(TMP + '/k.gif', {frame})", "error"),
        ("core huge dims list", "core.save_gif(TMP + '/l.gif', [np.zeros((8, 8, 3), np.uint8)] * 3, 10)", "ok"),
    ]
    for name, code, exp in gifs:
        spec(f"save_gif-{name}", code, exp)

    # lifecycle
    life = [
        ("env step after close", "e = fresh(); e.close(); e.step({'agent_0': 0, 'agent_1': 0})", "error"),
        ("env reset after close", "e = fresh(); e.close(); e.reset()", "error"),
        ("env get_state after close", "e = fresh(); e.close(); e.get_state()", "any"),
        ("env render after close", "e = envs.make('lbf-8x8-2p-2f', render_mode='rgb_array'); e.reset(); e.close(); e.render()", "error"),
        ("env state after close", "e = fresh(); e.close(); e.state()", "error"),
        ("env pickle after close", "e = fresh(); e.close(); pickle.dumps(e)", "any"),
        ("env deepcopy after close", "e = fresh(); e.close(); copy.deepcopy(e)", "any"),
        ("env double close", "e = fresh(); e.close(); e.close()", "any"),
        ("env step before reset", "e = envs.make('lbf-8x8-2p-2f'); e.step({'agent_0': 0, 'agent_1': 0})", "error"),
        ("core env step before reset", "e = core.Env('lbf-8x8-2p-2f', 0); e.step(np.zeros(2, np.int64))", "error"),
        ("env state before reset", "e = envs.make('lbf-8x8-2p-2f'); e.state()", "error"),
        ("env render before reset", "e = envs.make('lbf-8x8-2p-2f', render_mode='rgb_array'); e.render()", "error"),
        (
            "core env step after end",
            "e = core.Env('lbf-8x8-2p-2f', 0); e.reset()\nfor _ in range(60):\n    o, r, te, tr = e.step(np.zeros(2, np.int64))\n    if te or tr: break\ne.step(np.zeros(2, np.int64))",
            "error",
        ),
        ("vec step after close", "v = vfresh(); v.close(); v.step(np.zeros((4, 2), np.int64))", "error"),
        ("vec reset after close", "v = vfresh(); v.close(); v.reset()", "error"),
        ("vec get_state after close", "v = vfresh(); v.close(); v.get_state()", "any"),
        ("vec render after close", "v = vfresh(); v.close(); v.render(0)", "error"),
        ("vec pop_episodes after close", "v = vfresh(); v.close(); v.pop_episodes()", "any"),
        ("vec pickle after close", "v = vfresh(); v.close(); pickle.dumps(v)", "any"),
        ("vec step before reset", "v = envs.VecEnv('lbf-8x8-2p-2f', 2, seed=0); v.step(np.zeros((2, 2), np.int64))", "error"),
        ("vec set_state after close", "v = vfresh(n=2); s = v.get_state(); v.close(); v.set_state(s)", "error"),
        (
            "vec no autoreset step after end",
            "v = envs.VecEnv('lbf-8x8-2p-2f', 2, seed=0, autoreset=False); v.reset()\nfor _ in range(60):\n    v.step(np.zeros((2, 2), np.int64))",
            "error",
        ),
    ]
    for name, code, exp in life:
        spec(f"lifecycle-{name}", code, exp)
    pick = [
        ("_restore_env garbage", "core._restore_env(b'garbage')"),
        ("_restore_env empty", "core._restore_env(b'')"),
        ("_restore_env None", "core._restore_env(None)"),
        ("_restore_vec_env garbage", "core._restore_vec_env(b'\\x00' * 100)"),
        ("_restore_vec_env huge json", "core._restore_vec_env(b'[' * 200000)"),
        (
            "_restore_env tampered",
            "e = core.Env('lbf-8x8-2p-2f', 0); e.reset(); f, (b,) = e.__reduce__(); core._restore_env(b.replace(b'lbf', b'xyz', 1))",
        ),
        (
            "_restore_vec_env tampered",
            "v = core.VecEnv('lbf-8x8-2p-2f', 2, 0); f, (b,) = v.__reduce__(); core._restore_vec_env(b[: len(b) // 2])",
        ),
    ]
    for name, code in pick:
        spec(f"pickle-{name}", code, "error")

    # threads
    step4 = "v = vfresh(); a = np.zeros((4, 2), np.int64)\ndef go():\n    for _ in range(300):\n        v.step(a)\n"
    spec("threads-VecEnv.step-x4", step4 + "threads(4, go)", "any", 60)
    spec(
        "threads-core.VecEnv.step-x4",
        "v = core.VecEnv('lbf-8x8-2p-2f', 4, 0); o = np.zeros((4, 2, 75), np.float32); v.reset(o)\n"
        "r = np.zeros((4, 2), np.float32); te = np.zeros(4, bool); tr = np.zeros(4, bool); fo = np.zeros((4, 2, 75), np.float32)\n"
        "def go():\n    for _ in range(300):\n        v.step(np.zeros((4, 2), np.int64), o, r, te, tr, fo)\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-core.Env.step-x4",
        "e = core.Env('lbf-8x8-2p-2f', 0); e.reset()\ndef go():\n    for _ in range(300):\n        try:\n            e.step(np.zeros(2, np.int64))\n        except errors.LifecycleError as err:\n            if 'ended' in str(err) or 'reset' in str(err): e.reset()\n            else: raise\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-vec-step-and-reset",
        "v = vfresh(); a = np.zeros((4, 2), np.int64)\nn = [0]\ndef go():\n    for i in range(300):\n        (v.reset() if i % 2 else v.step(a))\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-vec-step-and-get_state",
        "v = vfresh(); a = np.zeros((4, 2), np.int64)\ndef go():\n    for i in range(300):\n        (v.get_state() if i % 2 else v.step(a))\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-vec-step-and-set_state",
        "v = vfresh(); a = np.zeros((4, 2), np.int64); s = v.get_state()\ndef go():\n    for i in range(200):\n        (v.set_state(s) if i % 2 else v.step(a))\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-vec-step-and-close",
        "v = vfresh(); a = np.zeros((4, 2), np.int64)\ndef go():\n    for i in range(300):\n        (v.close() if i == 150 else v.step(a))\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-vec-pop_episodes",
        "v = vfresh(); a = np.zeros((4, 2), np.int64)\ndef go():\n    for i in range(300):\n        v.pop_episodes(); v.step(a)\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-vec-render",
        "v = vfresh(); a = np.zeros((4, 2), np.int64)\ndef go():\n    for i in range(100):\n        v.render(0); v.step(a)\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-env-pettingzoo-step",
        "e = fresh()\ndef go():\n    for i in range(300):\n        if not e.agents: e.reset()\n        e.step({'agent_0': 0, 'agent_1': 0})\nthreads(4, go)",
        "any",
        60,
    )
    spec(
        "threads-own-envs",
        "def go():\n    v = vfresh()\n    for _ in range(200):\n        v.step(np.zeros((4, 2), np.int64))\nthreads(4, go)",
        "ok",
        60,
    )
    spec(
        "threads-register-tasks",
        'def go():\n    import uuid\n    envs.register_tasks(f\'[[task]]\\nid="t-{uuid.uuid4().hex}"\\nenv="lbf"\\nsize=8\\nplayers=2\\nfoods=1\')\n    envs.list_tasks()\nthreads(4, go)',
        "ok",
        60,
    )
    spec(
        "threads-vec-step-same-buffers-two-vecs",
        "v = vfresh(); w = vfresh()\nw.obs = v.obs\ndef go():\n    for _ in range(200):\n        v.step(np.zeros((4, 2), np.int64)); w.step(np.zeros((4, 2), np.int64))\nthreads(2, go)",
        "any",
        60,
    )


def _run_batch(specs: list[tuple[str, str, str, float]], tmp: Path) -> dict[str, dict]:
    """Run the snippets in a child; restart it after a death or a hang."""
    results: dict[str, dict] = {}
    remaining = list(specs)
    child = str(Path(__file__).with_name("pyapi_child.py"))
    while remaining:
        cases_file = tmp / "cases.json"
        res_file = tmp / "results.jsonl"
        if res_file.exists():
            res_file.unlink()
        cases_file.write_text(json.dumps([{"id": c[0], "code": c[1]} for c in remaining]))
        (tmp / "snip").mkdir(exist_ok=True)
        p = subprocess.Popen(
            [PY, child, str(cases_file), str(res_file), str(tmp / "snip")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=core.child_env(),
            start_new_session=True,
        )
        errq: queue.Queue[bytes] = queue.Queue()
        threading.Thread(target=lambda p=p, errq=errq: errq.put(p.stderr.read() if p.stderr else b""), daemon=True).start()
        seen = 0
        current: str | None = None
        started = time.monotonic()
        timeouts = {c[0]: c[3] for c in remaining}
        hung = False
        while True:
            lines = res_file.read_text().splitlines() if res_file.exists() else []
            for line in lines[seen:]:
                if not line.endswith("}"):
                    break
                row = json.loads(line)
                seen += 1
                if row["status"] == "start":
                    current, started = row["id"], time.monotonic()
                else:
                    results[row["id"]] = row
                    current = None
            if p.poll() is not None:
                # read what was written last
                lines = res_file.read_text().splitlines() if res_file.exists() else []
                for line in lines[seen:]:
                    row = json.loads(line)
                    if row["status"] == "start":
                        current = row["id"]
                    else:
                        results[row["id"]] = row
                        current = None
                break
            if current is not None and time.monotonic() - started > timeouts.get(current, 20):
                hung = True
                os.killpg(p.pid, 9)
                p.wait()
                break
            time.sleep(0.02)
        stderr = b""
        with contextlib.suppress(queue.Empty):
            stderr = errq.get(timeout=5)
        if current is not None and current not in results:
            if hung:
                results[current] = {"status": "hang", "message": f"no return within {timeouts.get(current, 20):.0f} s"}
            else:
                tail = stderr.decode("utf-8", "replace").strip().splitlines()[-3:]
                results[current] = {"status": "died", "message": f"child died (exit {p.returncode}): {' | '.join(tail)[:400]}"}
        elif p.returncode not in (0, None) and current is None and len(results) < len(specs):
            # died between snippets: blame the next one
            nxt = next((c[0] for c in remaining if c[0] not in results), None)
            if nxt:
                tail = stderr.decode("utf-8", "replace").strip().splitlines()[-3:]
                results[nxt] = {"status": "died", "message": f"child died (exit {p.returncode}): {' | '.join(tail)[:400]}"}
        remaining = [c for c in remaining if c[0] not in results]
    return results


_SIGNATURE = ("positional argument", "keyword argument", "required positional", "takes no arguments", "unexpected keyword")


def _classify(row: dict, expected: str) -> Result:
    st = row["status"]
    if st == "returned":
        return Result("wrong", "invalid input accepted (the call returned)") if expected == "error" else Result("accepted", "returned")
    if st == "wrong":
        return Result("wrong", row["message"])
    if st == "hang":
        return Result("crash", "hang: " + row["message"])
    if st == "died":
        return Result("crash", row["message"])
    what = f"{row['type']}: {row['message'][:300]} (at {row.get('where', '?')})"
    if row.get("mate"):
        if expected == "ok":
            return Result("wrong", f"valid input refused: {what}")
        return Result("clean", what)
    if row["type"] == "builtins.TypeError" and any(s in row["message"] for s in _SIGNATURE):
        return Result("clean", f"Python call error: {what}")
    return Result("crash", f"not a MateError: {what}")


def cases(work: Work, rng: random.Random) -> list[Case]:  # noqa: ARG001
    _build()
    specs = list(_specs)

    def batch(folder: Path) -> dict[str, dict]:
        return _run_batch(specs, folder)

    out = []
    for cid, code, exp, _ in specs:

        def go(case: Case, cid: str = cid, exp: str = exp) -> Result:
            results = work.fixture("pyapi-batch", batch)
            row = results.get(cid)
            if row is None:
                return Result("harness", "no result from the child")
            return _classify(row, exp)

        out.append(Case(cid, "python-api", code.replace("\n", "; "), exp, go, 0.1))
    return out
