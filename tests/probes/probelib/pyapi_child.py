"""Child process of the `python-api` category: runs snippets one after another and writes one
JSON line per snippet (`{"id", "status", "type", "mro", "message"}`) to the result file.

Run by `cat_pyapi` as `python pyapi_child.py CASES.json RESULTS.jsonl TMPDIR`; a snippet that
kills the interpreter or hangs is detected by the parent, which starts a new child for the rest.
"""

from __future__ import annotations

import copy
import json
import os
import pickle
import sys
import threading
import time
import traceback
from typing import Any

import numpy as np

import mate
import mate._core as core
import mate.envs as envs
import mate.errors as errors


class ProbeWrong(Exception):
    """Raised by a snippet when the call 'succeeded' but left something wrong."""


def keeps_state(env: Any, fn: Any) -> Any:
    """Run `fn`; if it raises, the env's state must be what it was before."""
    before = env.get_state()
    try:
        return fn()
    except BaseException:
        after = env.get_state()
        if after != before:
            raise ProbeWrong(f"a failed call changed the state: {_diff(before, after)}") from None
        raise


def _diff(a: Any, b: Any) -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        keys = [k for k in set(a) | set(b) if a.get(k) != b.get(k)]
        return f"keys {sorted(map(str, keys))[:5]}"
    return "differs"


def threads(n: int, fn: Any, *args: Any) -> None:
    """Run fn(*args) in n threads at once; re-raise the first non-MateError (a crash), or the
    first MateError (a typed refusal), or return (all succeeded)."""
    errs: list[BaseException] = []
    barrier = threading.Barrier(n)

    def body() -> None:
        try:
            barrier.wait()
            fn(*args)
        except BaseException as err:  # noqa: BLE001 - collected and re-raised
            errs.append(err)

    ts = [threading.Thread(target=body) for _ in range(n)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(60)
    if any(t.is_alive() for t in ts):
        raise ProbeWrong("a thread did not finish within 60 s (deadlock?)")
    bad = [e for e in errs if not isinstance(e, errors.MateError)]
    if bad:
        raise bad[0]
    if errs:
        raise errs[0]


def fresh(task: str = "lbf-8x8-2p-2f") -> envs.MateParallelEnv:
    e = envs.make(task, seed=0)
    e.reset()
    return e


def vfresh(task: str = "lbf-8x8-2p-2f", n: int = 4) -> envs.VecEnv:
    v = envs.VecEnv(task, n, seed=0)
    v.reset()
    return v


def main() -> int:
    cases_path, results_path, tmp = sys.argv[1:4]
    cases = json.loads(open(cases_path).read())
    out = open(results_path, "a", buffering=1)
    for case in cases:
        ns: dict[str, Any] = {
            "np": np,
            "mate": mate,
            "core": core,
            "envs": envs,
            "errors": errors,
            "threading": threading,
            "pickle": pickle,
            "copy": copy,
            "os": os,
            "time": time,
            "TMP": tmp,
            "keeps_state": keeps_state,
            "threads": threads,
            "fresh": fresh,
            "vfresh": vfresh,
            "ProbeWrong": ProbeWrong,
        }
        out.write(json.dumps({"id": case["id"], "status": "start"}) + "\n")
        try:
            exec(compile(case["code"], f"<{case['id']}>", "exec"), ns)
            row = {"status": "returned"}
        except ProbeWrong as err:
            row = {"status": "wrong", "message": str(err)[:500]}
        except BaseException as err:  # noqa: BLE001 - every exception is what we classify
            tb = traceback.extract_tb(err.__traceback__)
            where = f"{tb[-1].filename}:{tb[-1].lineno}" if tb else ""
            row = {
                "status": "raised",
                "type": f"{type(err).__module__}.{type(err).__qualname__}",
                "mate": isinstance(err, errors.MateError),
                "mro": [c.__name__ for c in type(err).__mro__],
                "message": str(err)[:500],
                "where": where,
            }
        row["id"] = case["id"]
        out.write(json.dumps(row) + "\n")
    out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
