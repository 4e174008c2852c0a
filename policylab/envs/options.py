"""Task options inside an env id: ``"rllab/CartPoleBalancing-v0?reset_mode=consistent"``.

A registered id names a task; keyword arguments of its constructor choose a variant of it (the
cart-poles' ``reset_mode``, the acrobot's ``max_torque``). Writing them into the id string keeps
everything that identifies an env by its id — :func:`policylab.make_vec`, a run's checkpoint, a
saved agent's ``evaluate``, the black-box population's copies — on the same variant, with no
second channel to forget. Values are JSON (``max_torque=3.0``); a plain word may stand bare
(``reset_mode=consistent``, as written); options are kept sorted so one variant has one id.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from policylab.errors import EnvError

SEP = "?"


def with_options(env_id: str, options: Mapping[str, Any] | None) -> str:
    """``env_id`` with ``options`` appended (sorted); ``env_id`` itself when there are none."""
    base, old = split_options(env_id)
    merged = {**old, **dict(options or {})}
    if not merged:
        return base
    parts = []
    for key in sorted(merged):
        v = merged[key]
        # a plain word stays bare (reset_mode=consistent: readable, and safe in file names)
        bare = isinstance(v, str) and v.replace("_", "").replace("-", "").isalnum() and \
            _parse(v) == v
        value = v if bare else json.dumps(v, separators=(",", ":"))
        if not key.isidentifier() or "&" in value:
            raise EnvError(f"task option {key}={merged[key]!r} cannot be written into an env id; "
                           "use an identifier key and a value without '&'.")
        parts.append(f"{key}={value}")
    return base + SEP + "&".join(parts)


def split_options(env_id: str) -> tuple[str, dict[str, Any]]:
    """(registered id, constructor options) of an id written by :func:`with_options`."""
    if SEP not in env_id:
        return env_id, {}
    base, _, text = env_id.partition(SEP)
    out: dict[str, Any] = {}
    for part in filter(None, text.split("&")):
        key, eq, raw = part.partition("=")
        if not eq or not key.isidentifier():
            raise EnvError(f"cannot read the task option {part!r} in {env_id!r}; write options "
                           "as ID?key=value&key=value (values in JSON).")
        out[key] = _parse(raw)
    return base, out


def _parse(raw: str) -> Any:
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw  # a bare string: reset_mode=consistent
