"""Exceptions whose message is one sentence naming the problem and the fix.

The CLI prints ``error: <message>`` for any :class:`PolicylabError` and exits with status 2,
so a user never sees a traceback for bad input.
"""

from __future__ import annotations


class PolicylabError(Exception):
    """Base class: the message is one sentence that names the problem and the fix."""


class ConfigError(PolicylabError, ValueError):
    """An invalid hyper-parameter, an unknown option or a malformed config file."""


class EnvError(PolicylabError, ValueError):
    """An unknown environment, an unsupported space, or bad data coming from an environment."""


class MDPError(PolicylabError, ValueError):
    """An ill-formed finite MDP (shapes, probabilities, rewards, discount) or gridworld map."""


class CheckpointError(PolicylabError):
    """A missing, truncated or tampered checkpoint directory."""
