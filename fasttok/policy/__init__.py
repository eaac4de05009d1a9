"""The ``policy`` extra: JAX code for training and deploying autoregressive policies on FAST tokens.

Install with ``pip install 'fasttok[policy]'``. This package imports nothing
heavy at import time; each submodule imports JAX itself and raises
:class:`fasttok.errors.MissingExtraError` when it is missing:

* :mod:`fasttok.policy.constraints_jax`: jit-able decoding masks over the
  tables of :mod:`fasttok.constraints`.
* :mod:`fasttok.policy.config` (no JAX), :mod:`fasttok.policy.model`: the
  transformer and its KV cache.
* :mod:`fasttok.policy.masks`, :mod:`fasttok.policy.decode`: constrained
  multi-trajectory decoding.
* :mod:`fasttok.policy.vocab`, :mod:`fasttok.policy.prompt`, :mod:`fasttok.policy.data`
  (numpy only): the vocabulary and id maps, the fast/realfast templates and
  their masks, episodes → tokenized training windows with prefix perturbation.
* :mod:`fasttok.policy.optimizer`, :mod:`fasttok.policy.train`,
  :mod:`fasttok.policy.checkpoints`, :mod:`fasttok.policy.finish`: the training
  recipe, ``main(TrainConfig)`` data-parallel over a device mesh, orbax
  checkpoints and the run bundle (``load_bundle``).
* :mod:`fasttok.policy.policy`: ``Policy`` (also ``from fasttok.policy import
  Policy``, imported on first use), the one deployment entry.
* :mod:`fasttok.policy.realtime` (numpy and threads only): ``RealtimeRunner``,
  the method's server/client on the wall clock around a ``Policy``.
* :mod:`fasttok.policy.serving` (``fasttok serve``) and :mod:`fasttok.policy.remote`
  (numpy and sockets only): a ``Policy`` served over TCP, and ``RemotePolicy``,
  the client a robot computer runs (over :mod:`fasttok.policy.wire`'s frames).
"""

from __future__ import annotations

from typing import Any

__all__ = ["Policy", "PolicyOutput"]


def __getattr__(name: str) -> Any:
    if name == "PolicyOutput":  # numpy only: a robot's RemotePolicy returns it without JAX
        from fasttok.policy.output import PolicyOutput

        return PolicyOutput
    if name in __all__:
        from fasttok.policy import policy as _policy

        return getattr(_policy, name)
    raise AttributeError(f"module 'fasttok.policy' has no attribute {name!r}")
